// Progress stream client: the SSE parser by the HTML standard's rules, and the client against a real
// HTTP server on loopback (bearer token, reconnection with Last-Event-ID, stop at a final state).
import http from 'node:http';
import { afterEach, describe, expect, it } from 'vitest';
import { SseParser, defaultIsFinal, openProgressStream } from '../../src/stream.js';

describe('SseParser', () => {
  it('joins data lines, names events, keeps ids and ignores comments', () => {
    const parser = new SseParser();
    const events = parser.push(': keep-alive\nid: 7\nevent: progress\ndata: {"a":\ndata: 1}\n\ndata: plain\n\n');
    expect(events).toEqual([
      { event: 'progress', data: '{"a":\n1}', id: '7' },
      { event: 'message', data: 'plain', id: '7' },
    ]);
  });

  it('gives the same events whatever the chunk boundaries and line endings', () => {
    const text = 'id: 1\r\ndata: one\r\n\r\nretry: 250\rdata:two\r\rdata: three\n\n';
    const whole = new SseParser().push(text);
    const parser = new SseParser();
    const pieces = [];
    for (const ch of text) pieces.push(...parser.push(ch));
    expect(pieces).toEqual(whole);
    expect(whole.map((e) => e.data)).toEqual(['one', 'two', 'three']);
    expect(parser.retryMs).toBe(250);
  });

  it('dispatches nothing for an event without data', () => {
    expect(new SseParser().push('event: ping\n\n')).toEqual([]);
  });
});

describe('defaultIsFinal', () => {
  it('ends on final job states only', () => {
    expect(defaultIsFinal({ event: 'progress', json: { state: 'running' } })).toBe(false);
    expect(defaultIsFinal({ event: 'progress', json: { state: 'succeeded' } })).toBe(true);
    expect(defaultIsFinal({ event: 'progress', json: { status: 'CANCELLED' } })).toBe(true);
    expect(defaultIsFinal({ event: 'end', data: '' })).toBe(true);
  });
});

describe('openProgressStream against a loopback server', () => {
  let server;
  afterEach(() => new Promise((resolve) => (server ? server.close(resolve) : resolve())));

  function listen(handler) {
    server = http.createServer(handler);
    return new Promise((resolve) =>
      server.listen(0, '127.0.0.1', () => resolve(`http://127.0.0.1:${server.address().port}/jobs/1/stream`)),
    );
  }

  it('sends the token, reconnects with Last-Event-ID after a drop and stops at the final state', async () => {
    const requests = [];
    const url = await listen((req, res) => {
      requests.push({ auth: req.headers.authorization, lastId: req.headers['last-event-id'] });
      res.writeHead(200, { 'Content-Type': 'text/event-stream' });
      if (requests.length === 1) {
        // First connection: two iterations, then the connection drops mid-job.
        res.write('retry: 20\n\n');
        res.write('id: 1\nevent: progress\ndata: {"state":"running","iteration":1}\n\n');
        res.end('id: 2\nevent: progress\ndata: {"state":"running","iteration":2}\n\n');
      } else {
        res.write('id: 3\nevent: progress\ndata: {"state":"running","iteration":3}\n\n');
        res.write('id: 4\nevent: progress\ndata: {"state":"succeeded","iteration":3}\n\n');
        // Left open on purpose: the client must close by itself after the final state.
      }
    });
    const seen = [];
    const states = [];
    const stream = openProgressStream(url, {
      token: 'secret',
      onEvent: (e) => seen.push([e.id, e.json.iteration, e.json.state]),
      onState: (s) => states.push(s),
    });
    await stream.done;
    expect(seen).toEqual([
      ['1', 1, 'running'],
      ['2', 2, 'running'],
      ['3', 3, 'running'],
      ['4', 3, 'succeeded'],
    ]);
    expect(requests).toEqual([
      { auth: 'Bearer secret', lastId: undefined },
      { auth: 'Bearer secret', lastId: '2' },
    ]);
    expect(states.at(-1)).toBe('closed');
  });

  it('gives up at once on 401 and reports the status', async () => {
    let count = 0;
    const url = await listen((req, res) => {
      count += 1;
      res.writeHead(401, { 'Content-Type': 'application/json' });
      res.end('{"detail":"bad token","code":"unauthorized"}');
    });
    const errors = [];
    const stream = openProgressStream(url, {
      token: 'wrong',
      onEvent: () => {},
      onError: (e) => errors.push(e.status),
    });
    await stream.done;
    expect(errors).toEqual([401]);
    expect(count).toBe(1);
  });

  it('stops when closed by the caller', async () => {
    const url = await listen((req, res) => {
      res.writeHead(200, { 'Content-Type': 'text/event-stream' });
      res.write('data: {"state":"running"}\n\n');
    });
    const seen = [];
    let stream;
    await new Promise((resolve) => {
      stream = openProgressStream(url, {
        onEvent: (e) => {
          seen.push(e.json.state);
          stream.close();
          resolve();
        },
      });
    });
    await stream.done;
    expect(seen).toEqual(['running']);
  });
});
