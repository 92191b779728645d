/**
 * Client of the hardware gateway's HTTP API, which drives the animatronic head over Modbus.
 *
 * `PUT /api/pose {"values": {actuator: value}}` commands a pose (the gateway clamps and slew-limits
 * it), `GET /api/status` reports `connected`, `estop_latched`, `faults` and `actual` positions, `POST /api/estop` stops
 * the head at once and `POST /api/reset` clears latched faults. Every call carries the gateway's
 * bearer token. The base URL and token are the user's settings: the gateway is its own service.
 */

export class GatewayError extends Error {
  constructor(status, detail) {
    super(detail);
    this.status = status;
  }
}

export class GatewayClient {
  /**
   * @param {string} baseUrl  e.g. "http://127.0.0.1:8100" (no trailing /api)
   * @param {string} token
   */
  constructor(baseUrl, token) {
    this.baseUrl = baseUrl.replace(/\/+$/, '');
    this.token = token;
  }

  async call(method, path, body, timeoutMs = 3000) {
    const controller = new AbortController();
    const timer = setTimeout(() => controller.abort(), timeoutMs);
    try {
      const response = await fetch(`${this.baseUrl}/api${path}`, {
        method,
        headers: { Authorization: `Bearer ${this.token}`, ...(body ? { 'Content-Type': 'application/json' } : {}) },
        body: body ? JSON.stringify(body) : undefined,
        signal: controller.signal,
      });
      const text = await response.text();
      let json = null;
      try {
        json = text ? JSON.parse(text) : null;
      } catch {
        json = { detail: text };
      }
      if (!response.ok)
        throw new GatewayError(response.status, (json && json.detail) || `gateway: HTTP ${response.status}`);
      return json;
    } catch (error) {
      if (error instanceof GatewayError) throw error;
      throw new GatewayError(
        0,
        error.name === 'AbortError' ? 'gateway did not answer in time' : `gateway unreachable: ${error.message}`,
      );
    } finally {
      clearTimeout(timer);
    }
  }

  status() {
    return this.call('GET', '/status');
  }
  /** @param {Record<string, number>} values */
  sendPose(values) {
    return this.call('PUT', '/pose', { values });
  }
  estop() {
    return this.call('POST', '/estop', {});
  }
  reset() {
    return this.call('POST', '/reset', {});
  }
}

/**
 * Actual positions from a status reply, by actuator name, whatever the reply nests them under.
 * @param {any} status
 * @returns {Record<string, number>}
 */
export function actualPositions(status) {
  if (!status || typeof status !== 'object') return {};
  const candidate = status.actual ?? status.actual_positions ?? status.positions ?? status.values ?? {};
  if (Array.isArray(candidate)) {
    return Object.fromEntries(candidate.filter((a) => a && a.name).map((a) => [a.name, Number(a.actual ?? a.value)]));
  }
  return Object.fromEntries(
    Object.entries(candidate).map(([k, v]) => [k, Number(typeof v === 'object' && v ? (v.actual ?? v.value) : v)]),
  );
}
