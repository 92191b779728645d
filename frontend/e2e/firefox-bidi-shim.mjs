#!/usr/bin/env node
// Debian's Firefox ESR for playwright-core, which the end-to-end test names as Firefox's executablePath.
//
// playwright-core drives a stock Firefox over WebDriver BiDi (its `moz-firefox` channel; its own patched
// Firefox build downloads from a CDN this machine cannot reach). Playwright 1.66 sends one BiDi command
// that Firefox ESR 153 does not implement yet, `emulation.setMediaFeaturesOverride` (it resets the
// emulated prefers-color-scheme, which the app does not use), and gives up on the "unknown command"
// error. This shim starts /usr/bin/firefox-esr with Playwright's arguments, puts a WebSocket relay in
// front of its BiDi endpoint, answers that one command with an empty success, and passes every other
// message through unchanged. Everything the test checks (pages, clicks, keys, drops, screenshots,
// WebGL) is Firefox's own behaviour.
import { spawn } from 'node:child_process';
import { createRequire } from 'node:module';
import readline from 'node:readline';

const require = createRequire(import.meta.url);
// playwright-core ships the `ws` package it uses itself; no other dependency is needed.
const { ws: WebSocket, wsServer: WebSocketServer } = require('playwright-core/lib/utilsBundle');

const FIREFOX = process.env.FACECLONING_FIREFOX || '/usr/bin/firefox-esr';
const ANSWERED_HERE = new Set(['emulation.setMediaFeaturesOverride']);

const firefox = spawn(FIREFOX, process.argv.slice(2), { stdio: ['ignore', 'inherit', 'pipe'] });
for (const signal of ['SIGTERM', 'SIGINT', 'SIGHUP']) process.on(signal, () => firefox.kill(signal));
firefox.on('exit', (code, signal) => process.exit(code ?? (signal ? 1 : 0)));

readline.createInterface({ input: firefox.stderr }).on('line', (line) => {
  const match = /WebDriver BiDi listening on (ws:\/\/\S+)/.exec(line);
  if (!match) {
    process.stderr.write(`${line}\n`);
    return;
  }
  const upstream = match[1];
  const server = new WebSocketServer({ host: '127.0.0.1', port: 0 });
  server.on('listening', () =>
    process.stderr.write(`WebDriver BiDi listening on ws://127.0.0.1:${server.address().port}\n`),
  );
  server.on('connection', (client, request) => relay(client, `${upstream}${request.url}`));
});

function relay(client, url) {
  const browser = new WebSocket(url, { perMessageDeflate: false, maxPayload: 256 * 1024 * 1024 });
  const pending = [];
  browser.on('open', () => {
    for (const message of pending.splice(0)) browser.send(message);
  });
  browser.on('message', (data) => client.send(data.toString()));
  browser.on('close', () => client.close());
  browser.on('error', () => client.close());
  client.on('close', () => browser.close());
  client.on('message', (data) => {
    const text = data.toString();
    let message = null;
    try {
      message = JSON.parse(text);
    } catch {
      /* not ours to judge: pass it on */
    }
    if (message && ANSWERED_HERE.has(message.method)) {
      client.send(JSON.stringify({ type: 'success', id: message.id, result: {} }));
      return;
    }
    if (browser.readyState === WebSocket.OPEN) browser.send(text);
    else pending.push(text);
  });
}
