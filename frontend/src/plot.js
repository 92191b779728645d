/**
 * The convergence plot of a job: objective (log scale, left axis) and mean matching error in mm
 * (linear, right axis) against the iteration, drawn on a 2D canvas.
 *
 * Optimizations report many orders of magnitude of objective, hence its log axis; the matching error
 * is what the designer reads in mm, hence its own linear axis.
 */

const COLORS = { objective: '#4fa3ff', error: '#ff9f43', axis: '#aab2bf', grid: '#3a4150' };

export class ConvergencePlot {
  /** @param {HTMLCanvasElement} canvas */
  constructor(canvas) {
    this.canvas = canvas;
    /** @type {Array<{iteration: number, objective: number|null, error: number|null}>} */
    this.points = [];
  }

  /** Adds one progress report; repeated iterations replace the earlier point. */
  add(iteration, objective, errorMm) {
    const point = { iteration, objective: finite(objective), error: finite(errorMm) };
    const last = this.points[this.points.length - 1];
    if (last && last.iteration === iteration) this.points[this.points.length - 1] = point;
    else this.points.push(point);
  }

  clear() {
    this.points = [];
  }

  draw() {
    const canvas = this.canvas;
    canvas.dataset.points = String(this.points.length);
    const ratio = window.devicePixelRatio || 1;
    const width = canvas.clientWidth || 480;
    const height = canvas.clientHeight || 220;
    canvas.width = Math.round(width * ratio);
    canvas.height = Math.round(height * ratio);
    const ctx = canvas.getContext('2d');
    ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
    ctx.clearRect(0, 0, width, height);
    ctx.font = '12px system-ui, sans-serif';
    const pad = { left: 64, right: 60, top: 14, bottom: 30 };
    const w = width - pad.left - pad.right;
    const hgt = height - pad.top - pad.bottom;
    ctx.strokeStyle = COLORS.axis;
    ctx.strokeRect(pad.left, pad.top, w, hgt);
    ctx.fillStyle = COLORS.axis;
    ctx.textAlign = 'center';
    ctx.fillText('iteration', pad.left + w / 2, height - 6);
    if (this.points.length === 0) {
      ctx.fillText('no progress reported yet', pad.left + w / 2, pad.top + hgt / 2);
      return;
    }
    const xs = this.points.map((p) => p.iteration);
    const xMin = Math.min(...xs);
    const xMax = Math.max(xMin + 1, ...xs);
    const X = (x) => pad.left + ((x - xMin) / (xMax - xMin)) * w;

    const objectives = this.points.filter((p) => p.objective !== null && p.objective > 0);
    if (objectives.length) {
      const logs = objectives.map((p) => Math.log10(p.objective));
      const lo = Math.floor(Math.min(...logs));
      const hi = Math.max(lo + 1, Math.ceil(Math.max(...logs)));
      const Y = (v) => pad.top + hgt - ((Math.log10(v) - lo) / (hi - lo)) * hgt;
      ctx.textAlign = 'right';
      for (let e = lo; e <= hi; e++) {
        const y = Y(10 ** e);
        ctx.strokeStyle = COLORS.grid;
        ctx.beginPath();
        ctx.moveTo(pad.left, y);
        ctx.lineTo(pad.left + w, y);
        ctx.stroke();
        ctx.fillStyle = COLORS.objective;
        ctx.fillText(`1e${e}`, pad.left - 6, y + 4);
      }
      line(
        ctx,
        objectives.map((p) => [X(p.iteration), Y(p.objective)]),
        COLORS.objective,
      );
    }
    const errors = this.points.filter((p) => p.error !== null);
    if (errors.length) {
      const top = Math.max(...errors.map((p) => p.error)) * 1.1 || 1;
      const Y = (v) => pad.top + hgt - (v / top) * hgt;
      ctx.textAlign = 'left';
      ctx.fillStyle = COLORS.error;
      for (let i = 0; i <= 4; i++)
        ctx.fillText(`${((top * i) / 4).toFixed(2)} mm`, pad.left + w + 6, Y((top * i) / 4) + 4);
      line(
        ctx,
        errors.map((p) => [X(p.iteration), Y(p.error)]),
        COLORS.error,
      );
    }
    ctx.textAlign = 'left';
    ctx.fillStyle = COLORS.objective;
    ctx.fillText('objective', pad.left + 8, pad.top + 16);
    ctx.fillStyle = COLORS.error;
    ctx.fillText('mean matching error', pad.left + 90, pad.top + 16);
    ctx.fillStyle = COLORS.axis;
    ctx.textAlign = 'center';
    ctx.fillText(String(xMin), pad.left, pad.top + hgt + 14);
    ctx.fillText(String(xMax), pad.left + w, pad.top + hgt + 14);
  }
}

function finite(x) {
  return typeof x === 'number' && Number.isFinite(x) ? x : null;
}

function line(ctx, points, color) {
  ctx.strokeStyle = color;
  ctx.fillStyle = color;
  ctx.lineWidth = 2;
  ctx.beginPath();
  points.forEach(([x, y], i) => (i ? ctx.lineTo(x, y) : ctx.moveTo(x, y)));
  ctx.stroke();
  for (const [x, y] of points) ctx.fillRect(x - 2, y - 2, 4, 4);
  ctx.lineWidth = 1;
}
