/**
 * Client of the service's live progress stream (server-sent events).
 *
 * A job's progress (stage, iteration, objective, matching error, ETA) arrives as `text/event-stream`.
 * The browser's `EventSource` cannot send the bearer token, so the stream is read with `fetch` and
 * parsed here by the rules of the HTML standard (fields `event`, `data`, `id`, `retry`; comment lines
 * keep the connection alive). When the connection drops before the job ends, the client reconnects
 * after the server's `retry` delay and sends `Last-Event-ID`, so the server can resume where it was.
 */

/**
 * @typedef {object} StreamEvent
 * @property {string} event  event type ("message" when the server named none)
 * @property {string} data   the data lines joined by "\n"
 * @property {string} id     last event id seen on this stream
 */

/** Incremental parser: feed it text chunks split anywhere, get whole events back. */
export class SseParser {
  constructor() {
    this.buffer = '';
    this.eventType = '';
    this.dataLines = [];
    this.lastEventId = '';
    /** @type {number | null} reconnection delay the server asked for, ms */
    this.retryMs = null;
  }

  /**
   * @param {string} chunk
   * @returns {StreamEvent[]}
   */
  push(chunk) {
    this.buffer += chunk;
    const events = [];
    // A line ends at CRLF, LF or CR; a CR at the very end may be the first half of a CRLF.
    for (;;) {
      const match = /\r\n|\n|\r/.exec(this.buffer);
      if (!match) break;
      if (match[0] === '\r' && match.index === this.buffer.length - 1) break;
      const line = this.buffer.slice(0, match.index);
      this.buffer = this.buffer.slice(match.index + match[0].length);
      const event = this.line(line);
      if (event) events.push(event);
    }
    return events;
  }

  line(line) {
    if (line === '') return this.dispatch();
    if (line.startsWith(':')) return null;
    const colon = line.indexOf(':');
    const field = colon < 0 ? line : line.slice(0, colon);
    let value = colon < 0 ? '' : line.slice(colon + 1);
    if (value.startsWith(' ')) value = value.slice(1);
    if (field === 'event') this.eventType = value;
    else if (field === 'data') this.dataLines.push(value);
    else if (field === 'id' && !value.includes('\0')) this.lastEventId = value;
    else if (field === 'retry' && /^\d+$/.test(value)) this.retryMs = Number(value);
    return null;
  }

  dispatch() {
    const had = this.dataLines.length > 0;
    const event = { event: this.eventType || 'message', data: this.dataLines.join('\n'), id: this.lastEventId };
    this.eventType = '';
    this.dataLines = [];
    return had ? event : null;
  }
}

/** Job states after which no more progress comes. */
export const FINAL_STATES = new Set(['succeeded', 'failed', 'cancelled', 'success', 'failure', 'revoked']);

/**
 * Opens a progress stream and calls `onEvent` with each parsed event (its `data` JSON-decoded into
 * `json` when it is JSON). Reconnects until `isFinal(event)` says the job is over or `close()`.
 * @param {string} url
 * @param {object} options
 * @param {string} [options.token]   bearer token
 * @param {(e: StreamEvent & {json?: any}) => void} options.onEvent
 * @param {(e: StreamEvent & {json?: any}) => boolean} [options.isFinal]
 * @param {(error: Error) => void} [options.onError]  every failed attempt (the client keeps trying)
 * @param {(state: string) => void} [options.onState]  "connecting" | "open" | "closed"
 * @param {number} [options.retryMs]  delay before reconnecting when the server set none
 * @param {number} [options.maxRetries]  consecutive failed attempts before giving up
 * @param {typeof fetch} [options.fetchImpl]
 * @returns {{close: () => void, done: Promise<void>}}
 */
export function openProgressStream(url, options) {
  const {
    token,
    onEvent,
    isFinal = defaultIsFinal,
    onError = () => {},
    onState = () => {},
    retryMs = 1000,
    maxRetries = 20,
    fetchImpl = globalThis.fetch.bind(globalThis),
  } = options;
  const controller = new AbortController();
  let closed = false;
  let lastEventId = '';
  let serverRetryMs = null;

  const close = () => {
    closed = true;
    controller.abort();
  };

  async function attempt() {
    const headers = { Accept: 'text/event-stream' };
    if (token) headers.Authorization = `Bearer ${token}`;
    if (lastEventId) headers['Last-Event-ID'] = lastEventId;
    onState('connecting');
    const response = await fetchImpl(url, { headers, signal: controller.signal, cache: 'no-store' });
    if (!response.ok) {
      const error = new Error(`progress stream: HTTP ${response.status}`);
      error.status = response.status;
      throw error;
    }
    onState('open');
    const parser = new SseParser();
    const decoder = new TextDecoder();
    const reader = response.body.getReader();
    for (;;) {
      const { value, done } = await reader.read();
      if (done) break;
      for (const event of parser.push(decoder.decode(value, { stream: true }))) {
        lastEventId = event.id;
        const withJson = { ...event };
        try {
          withJson.json = JSON.parse(event.data);
        } catch {
          /* plain text event */
        }
        onEvent(withJson);
        if (isFinal(withJson)) {
          closed = true;
          controller.abort();
          return;
        }
      }
      if (parser.retryMs !== null) serverRetryMs = parser.retryMs;
    }
  }

  const done = (async () => {
    let failures = 0;
    while (!closed) {
      try {
        await attempt();
        failures = 0;
      } catch (error) {
        if (closed) break;
        failures += 1;
        onError(error);
        // 4xx other than 408/429 will not get better by retrying (unknown job, bad token).
        if (
          (error.status >= 400 && error.status < 500 && error.status !== 408 && error.status !== 429) ||
          failures >= maxRetries
        ) {
          closed = true;
          break;
        }
      }
      if (!closed) await new Promise((resolve) => setTimeout(resolve, serverRetryMs ?? retryMs));
    }
    onState('closed');
  })();

  return { close, done };
}

/** A progress event ends the stream when it carries a final job state. */
export function defaultIsFinal(event) {
  if (['end', 'done', 'final'].includes(event.event)) return true;
  const state = event.json && (event.json.state ?? event.json.status);
  return typeof state === 'string' && FINAL_STATES.has(state.toLowerCase());
}
