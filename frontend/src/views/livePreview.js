/**
 * The Actuation page's instant preview: the latest succeeded `preview` job of the project (its
 * preview.npz and preview.json) evaluated in the browser on every slider move, the model's held-out
 * error for the pose's region shown beside it, and, after "Simulate exactly", the difference between
 * the preview and the FEM surface.
 *
 * Frame times: for each slider event, the time from the event's timestamp to the animation frame that
 * drew the new face (the viewer renders in the same frame, before this callback), kept in
 * `frameTimesMs` for tests to read.
 */
import { PreviewModel, expectedError } from '../preview.js';
import { formatNumber } from '../ui.js';

const FRAME_TIMES_KEPT = 1000;

/** The latest succeeded preview job of a project (optionally of one bundle file), or null. */
async function latestPreviewJob(api, projectId, bundleFileId) {
  const jobs = await api.listJobs(projectId);
  const done = jobs.filter(
    (j) =>
      j.kind === 'preview' && j.state === 'succeeded' && (bundleFileId == null || j.params.bundle === bundleFileId),
  );
  done.sort((a, b) => b.id - a.id);
  return done[0] || null;
}

/**
 * The actuation in the model's order from the gateway's actual positions ({name: value}), or null
 * when the head reports no finite value for one of the model's actuators.
 */
export function actuationOf(names, actual) {
  const values = names.map((name) => Number(actual[name]));
  return values.every((v) => Number.isFinite(v)) && names.every((name) => name in actual) ? values : null;
}

export class LivePreview {
  constructor(model, report, jobId) {
    this.model = model;
    this.report = report;
    this.jobId = jobId;
    this.positions = new Float32Array(model.size);
    this.displacement = new Float32Array(model.vertexCount);
    // The head's actual pose (from the gateway), predicted into buffers of its own.
    this.actualPositions = new Float32Array(model.size);
    this.actualDisplacement = new Float32Array(model.vertexCount);
    this.frameTimesMs = [];
  }

  /** The preview of the project's latest preview job, or null when it has none. */
  static async load(api, projectId, bundleFileId) {
    const job = await latestPreviewJob(api, projectId, bundleFileId);
    if (!job) return null;
    const artifacts = await api.listArtifacts(job.id);
    const find = (name) => artifacts.find((a) => a.name === name);
    if (!find('preview.npz') || !find('preview.json')) return null;
    const [npz, json] = await Promise.all([
      api.artifactContent(find('preview.npz').id),
      api.artifactContent(find('preview.json').id),
    ]);
    const report = JSON.parse(new TextDecoder().decode(json));
    return new LivePreview(PreviewModel.fromNpz(npz), report, job.id);
  }

  /** A mesh (DecodedMesh) of the predicted surface for `actuation`, sharing this preview's arrays. */
  mesh(actuation) {
    this.predict(actuation);
    return { positions: this.positions, indices: this.model.faces, fields: {} };
  }

  /** Predicts into `positions` and the distance each vertex moved from rest into `displacement`. */
  predict(actuation) {
    return this.predictInto(actuation, this.positions, this.displacement);
  }

  /** As `predict`, into `actualPositions` and `actualDisplacement`. */
  predictActual(actuation) {
    return this.predictInto(actuation, this.actualPositions, this.actualDisplacement);
  }

  predictInto(actuation, positions, displacement) {
    this.model.predict(actuation, positions);
    const rest = this.model.restOuter;
    // sqrt of the sum, not Math.hypot: hypot guards against overflow that millimetres never reach, at
    // several times the cost, on every vertex of every slider event.
    for (let i = 0; i < displacement.length; i++) {
      const dx = positions[3 * i] - rest[3 * i];
      const dy = positions[3 * i + 1] - rest[3 * i + 1];
      const dz = positions[3 * i + 2] - rest[3 * i + 2];
      displacement[i] = Math.sqrt(dx * dx + dy * dy + dz * dz);
    }
    return positions;
  }

  /** The text beside the face: the held-out error of the model where this pose lies. */
  describe(actuation) {
    const reach = this.model.reach(actuation);
    const row = expectedError(this.report, reach);
    const where = row.reach
      ? `poses reaching ${formatNumber(row.reach[0])}–${formatNumber(row.reach[1])} of their ranges`
      : 'all held-out poses';
    const poses = row.poses ?? this.report.held_out_error.poses;
    return {
      text: `instant preview (job #${this.jobId}): expected error mean ${formatNumber(row.mean_mm)} mm, p95 ${formatNumber(row.p95_mm)} mm, max ${formatNumber(row.max_mm)} mm (${where}; ${poses} held-out FEM pose${poses === 1 ? '' : 's'})`,
      row,
    };
  }

  /** Records one frame time: from the slider event to the frame that shows its pose. */
  timeFrame(eventTimeStamp) {
    requestAnimationFrame(() => {
      this.frameTimesMs.push(performance.now() - eventTimeStamp);
      if (this.frameTimesMs.length > FRAME_TIMES_KEPT) this.frameTimesMs.shift();
    });
  }

  /** Per-vertex distance (q,) between a surface (3q,) and the current preview. */
  difference(positions) {
    const out = new Float32Array(this.model.vertexCount);
    for (let i = 0; i < out.length; i++) {
      out[i] = Math.hypot(
        positions[3 * i] - this.positions[3 * i],
        positions[3 * i + 1] - this.positions[3 * i + 1],
        positions[3 * i + 2] - this.positions[3 * i + 2],
      );
    }
    return out;
  }
}
