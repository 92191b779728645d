/**
 * Small DOM helpers shared by the views: element construction, messages and formatting.
 *
 * The app has no framework: each view builds its DOM with `h` and owns what it created.
 */

/**
 * Creates an element: `h('button', {class: 'primary', onclick}, 'Save')`.
 * @param {string} tag
 * @param {Record<string, any>} [attrs]
 * @param {...(Node|string|number|null|undefined|false)} children
 * @returns {HTMLElement}
 */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs || {})) {
    if (value === undefined || value === null || value === false) continue;
    if (key.startsWith('on') && typeof value === 'function') el.addEventListener(key.slice(2), value);
    else if (key === 'class') el.className = value;
    else if (key === 'dataset') Object.assign(el.dataset, value);
    else if (key === 'style' && typeof value === 'object') Object.assign(el.style, value);
    else if (key in el && typeof value !== 'string') el[key] = value;
    else el.setAttribute(key, value === true ? '' : String(value));
  }
  for (const child of children.flat()) {
    if (child === null || child === undefined || child === false) continue;
    el.append(child instanceof Node ? child : String(child));
  }
  return el;
}

/** A message area; `show(text, kind)` with kind "error" | "ok" | "info". */
export function messageBox(testid) {
  const box = h('p', { class: 'message', role: 'status', 'aria-live': 'polite', dataset: { testid } });
  box.hidden = true;
  box.show = (text, kind = 'info') => {
    box.textContent = text;
    box.className = `message ${kind}`;
    box.hidden = !text;
  };
  return box;
}

/** The error sentence of an ApiError (with field details for 422), or of any error. */
export function describeError(error) {
  if (error && Array.isArray(error.errors) && error.errors.length) {
    const fields = error.errors.map((e) => `${(e.loc || []).filter((l) => l !== 'body').join('.')}: ${e.msg}`);
    return `${error.message} (${fields.join('; ')})`;
  }
  return (error && error.message) || String(error);
}

export function formatBytes(n) {
  if (n < 1024) return `${n} B`;
  if (n < 1024 ** 2) return `${(n / 1024).toFixed(1)} KiB`;
  return `${(n / 1024 ** 2).toFixed(1)} MiB`;
}

export function formatDuration(seconds) {
  if (seconds === null || seconds === undefined || !Number.isFinite(seconds)) return '–';
  if (seconds < 60) return `${Math.round(seconds)} s`;
  const m = Math.floor(seconds / 60);
  return `${m} min ${Math.round(seconds - 60 * m)} s`;
}

export function formatNumber(x, digits = 3) {
  if (x === null || x === undefined || !Number.isFinite(x)) return '–';
  const a = Math.abs(x);
  return a !== 0 && (a < 1e-3 || a >= 1e5) ? x.toExponential(digits - 1) : x.toPrecision(digits);
}

export function formatTime(iso) {
  if (!iso) return '–';
  const d = new Date(iso);
  return Number.isNaN(d.getTime()) ? iso : d.toISOString().replace('T', ' ').slice(0, 19);
}
