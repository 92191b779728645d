// Starts the real facecloning stack for the end-to-end tests: the FastAPI backend (serving the built
// frontend from frontend/dist), one Celery worker, and, when the gateway commands exist, the simulated
// head and the hardware gateway — each on a free loopback port, with a fresh temporary data directory
// and a Redis database of its own (so other suites' workers on the same Redis never take our jobs).
import { spawn, execFileSync } from 'node:child_process';
import fs from 'node:fs';
import net from 'node:net';
import os from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { zipSync } from 'fflate';

export const REPO = path.resolve(path.dirname(fileURLToPath(import.meta.url)), '../..');
const BIN = path.join(REPO, '.venv', 'bin');
export const FACECLONING = path.join(BIN, 'facecloning');

/** Zips a bundle directory (the demo build writes a directory; the service takes the zip). */
export function zipDirectory(dir) {
  const files = {};
  const walk = (sub) => {
    for (const entry of fs.readdirSync(path.join(dir, sub), { withFileTypes: true })) {
      const rel = sub ? `${sub}/${entry.name}` : entry.name;
      if (entry.isDirectory()) walk(rel);
      else files[rel] = new Uint8Array(fs.readFileSync(path.join(dir, rel)));
    }
  };
  walk('');
  return Buffer.from(zipSync(files, { level: 6 }));
}

export function freePort() {
  return new Promise((resolve, reject) => {
    const server = net.createServer();
    server.once('error', reject);
    server.listen(0, '127.0.0.1', () => {
      const { port } = server.address();
      server.close(() => resolve(port));
    });
  });
}

async function waitFor(description, check, timeoutMs, processes) {
  const deadline = Date.now() + timeoutMs;
  let lastError = null;
  while (Date.now() < deadline) {
    for (const p of processes) {
      if (p.exitCode !== null)
        throw new Error(
          `${p.label} exited with ${p.exitCode} while waiting for ${description}:\n${p.output().slice(-3000)}`,
        );
    }
    try {
      if (await check()) return;
    } catch (error) {
      lastError = error;
    }
    await new Promise((r) => setTimeout(r, 250));
  }
  throw new Error(
    `timed out after ${timeoutMs} ms waiting for ${description}${lastError ? `: ${lastError.message}` : ''}`,
  );
}

export class Stack {
  constructor() {
    this.dir = fs.mkdtempSync(path.join(os.tmpdir(), 'facecloning-e2e-'));
    this.processes = [];
    // Redis databases 10-15 are left to test runs; pick one per run.
    this.redisDb = 10 + Math.floor(Math.random() * 6);
    this.env = {
      ...process.env,
      FACECLONING_DATA_DIR: path.join(this.dir, 'data'),
      REDIS_URL: `redis://127.0.0.1:6379/${this.redisDb}`,
      FACECLONING_ENVIRONMENT: 'development',
      PYTHONUNBUFFERED: '1',
    };
    delete this.env.DATABASE_URL;
  }

  /** Runs a facecloning CLI command to completion; returns its stdout. */
  cli(args, timeoutMs = 240000) {
    try {
      return execFileSync(FACECLONING, args, {
        cwd: REPO,
        env: this.env,
        encoding: 'utf8',
        timeout: timeoutMs,
        stdio: ['ignore', 'pipe', 'pipe'],
      });
    } catch (error) {
      throw new Error(
        `facecloning ${args.join(' ')} failed (${error.status ?? error.signal}): ${String(error.stderr || error.message).slice(-2000)}`,
        { cause: error },
      );
    }
  }

  /** Runs a Python script with the project's interpreter (engine code, e.g. e2e/pose_bundle.py); returns its stdout. */
  python(args, timeoutMs = 120000) {
    try {
      return execFileSync(path.join(BIN, 'python'), args, {
        cwd: REPO,
        env: this.env,
        encoding: 'utf8',
        timeout: timeoutMs,
        stdio: ['ignore', 'pipe', 'pipe'],
      });
    } catch (error) {
      throw new Error(
        `python ${args.join(' ')} failed (${error.status ?? error.signal}): ${String(error.stderr || error.message).slice(-2000)}`,
        { cause: error },
      );
    }
  }

  /** Whether the CLI has a sub-command (argparse lists them as {a,b,...} in its usage). */
  hasCommand(name) {
    if (!this.commands) {
      const choices = /\{([a-z0-9_,-]+)\}/.exec(this.cli(['--help'], 60000));
      this.commands = new Set(choices ? choices[1].split(',') : []);
    }
    return this.commands.has(name);
  }

  spawn(label, command, args, extraEnv = {}) {
    const logPath = path.join(this.dir, `${label}.log`);
    const log = fs.openSync(logPath, 'a');
    const child = spawn(command, args, {
      cwd: REPO,
      env: { ...this.env, ...extraEnv },
      stdio: ['ignore', log, log],
      detached: true,
    });
    child.label = label;
    child.output = () => fs.readFileSync(logPath, 'utf8');
    this.processes.push(child);
    return child;
  }

  async start({ gateway = true } = {}) {
    fs.mkdirSync(this.env.FACECLONING_DATA_DIR, { recursive: true });
    const lines = this.cli(['admin', 'create-user', 'e2e-designer']).trim().split('\n');
    this.token = lines[lines.length - 1].trim();
    this.port = await freePort();
    this.url = `http://127.0.0.1:${this.port}`;
    this.spawn('backend', path.join(BIN, 'python'), [
      '-m',
      'uvicorn',
      'backend.main:app',
      '--host',
      '127.0.0.1',
      '--port',
      String(this.port),
    ]);
    this.spawn('worker', path.join(BIN, 'celery'), [
      '-A',
      'worker.celery_app',
      'worker',
      '--loglevel=INFO',
      '--concurrency=1',
      '-n',
      `e2e-${process.pid}@%h`,
    ]);
    await waitFor(
      'the backend to answer /api/health',
      async () => (await fetch(`${this.url}/api/health`)).ok,
      60000,
      this.processes,
    );
    if (gateway && this.hasCommand('gateway') && this.hasCommand('simulated-head')) {
      ({ url: this.gatewayUrl, token: this.gatewayToken } = await this.startHead('gateway'));
    }
    return this;
  }

  /**
   * Starts a simulated head and a hardware gateway in front of it (the demo head's register map unless
   * one is named); resolves to the gateway's { url, token }. label names their logs and files.
   */
  async startHead(label, { registerMap = null } = {}) {
    const headPort = await freePort();
    const port = await freePort();
    const token = `e2e-${label}-token-${process.pid}`;
    const url = `http://127.0.0.1:${port}`;
    const map = registerMap ? ['--register-map', registerMap] : [];
    this.spawn(`${label}-simulated-head`, FACECLONING, ['simulated-head', '--port', String(headPort), ...map]);
    this.spawn(label, FACECLONING, ['gateway', '--head', `127.0.0.1:${headPort}`, '--port', String(port), ...map], {
      GATEWAY_TOKEN: token,
      GATEWAY_CORS_ORIGINS: this.url,
      // The test's own audit trail and e-stop latch: a latch it leaves must not reach the next run.
      GATEWAY_AUDIT_LOG: path.join(this.dir, `${label}-audit.jsonl`),
      GATEWAY_ESTOP_LATCH: path.join(this.dir, `${label}-estop.json`),
    });
    await waitFor(
      `the ${label} to answer`,
      async () => {
        const r = await fetch(`${url}/api/status`, { headers: { Authorization: `Bearer ${token}` } });
        return r.status < 500;
      },
      30000,
      this.processes,
    );
    return { url, token };
  }

  /** Waits until the worker process has connected to Redis (its log says "ready"). */
  async workerReady(timeoutMs = 60000) {
    const worker = this.processes.find((p) => p.label === 'worker');
    await waitFor(
      'the Celery worker to be ready',
      async () => /ready\./.test(worker.output()),
      timeoutMs,
      this.processes,
    );
  }

  logs() {
    return this.processes.map((p) => `--- ${p.label} ---\n${p.output().slice(-4000)}`).join('\n');
  }

  async stop() {
    for (const p of this.processes) {
      if (p.exitCode === null) {
        try {
          process.kill(-p.pid, 'SIGTERM');
        } catch {
          /* already gone */
        }
      }
    }
    const deadline = Date.now() + 10000;
    for (const p of this.processes) {
      while (p.exitCode === null && p.signalCode === null && Date.now() < deadline)
        await new Promise((r) => setTimeout(r, 100));
      if (p.exitCode === null && p.signalCode === null) {
        try {
          process.kill(-p.pid, 'SIGKILL');
        } catch {
          /* already gone */
        }
      }
    }
    if (!process.env.FACECLONING_E2E_KEEP) fs.rmSync(this.dir, { recursive: true, force: true });
  }
}
