/**
 * Client of the facecloning REST API (docs/api.md): bearer token, one error model, raw-body uploads
 * with progress.
 *
 * Every failure becomes an `ApiError` carrying the service's `{detail, code, errors}` so views can show
 * the sentence next to the field or file it concerns. Uploads go through XMLHttpRequest because
 * `fetch` reports no upload progress.
 */

export class ApiError extends Error {
  /**
   * @param {number} status
   * @param {{detail?: string, code?: string, errors?: Array<{loc: any[], msg: string}>}} body
   */
  constructor(status, body) {
    super(body.detail || `HTTP ${status}`);
    this.status = status;
    this.code = body.code || 'http_error';
    this.errors = body.errors || [];
  }
}

async function errorFrom(response) {
  let body;
  try {
    body = await response.json();
  } catch {
    body = { detail: `${response.status} ${response.statusText}` };
  }
  if (typeof body.detail !== 'string') body = { ...body, detail: JSON.stringify(body.detail) };
  return new ApiError(response.status, body);
}

export class ApiClient {
  /**
   * @param {string} token
   * @param {string} [base]  API root, "/api" when the app is served beside the API
   */
  constructor(token, base = '/api') {
    this.token = token;
    this.base = base.replace(/\/$/, '');
  }

  headers(extra = {}) {
    return { Authorization: `Bearer ${this.token}`, ...extra };
  }

  /** JSON request; resolves to the parsed body (null for 204) and the total count of a list. */
  async request(method, path, body) {
    const init = { method, headers: this.headers() };
    if (body !== undefined) {
      init.headers['Content-Type'] = 'application/json';
      init.body = JSON.stringify(body);
    }
    const response = await fetch(this.base + path, init);
    if (!response.ok) throw await errorFrom(response);
    if (response.status === 204) return null;
    return response.json();
  }

  get(path) {
    return this.request('GET', path);
  }
  post(path, body = {}) {
    return this.request('POST', path, body);
  }
  patch(path, body) {
    return this.request('PATCH', path, body);
  }
  delete(path) {
    return this.request('DELETE', path);
  }

  /** Raw bytes of a download (file content, artifact). */
  async bytes(path) {
    const response = await fetch(this.base + path, { headers: this.headers() });
    if (!response.ok) throw await errorFrom(response);
    return response.arrayBuffer();
  }

  me() {
    return this.get('/users/me');
  }
  listProjects() {
    return this.get('/projects?limit=200');
  }
  createProject(name) {
    return this.post('/projects', { name });
  }
  renameProject(id, name) {
    return this.patch(`/projects/${id}`, { name });
  }
  deleteProject(id) {
    return this.delete(`/projects/${id}`);
  }
  readProject(id) {
    return this.get(`/projects/${id}`);
  }
  listFiles(projectId) {
    return this.get(`/projects/${projectId}/files?limit=200`);
  }
  deleteFile(id) {
    return this.delete(`/files/${id}`);
  }
  fileContent(id) {
    return this.bytes(`/files/${id}/content`);
  }
  listKinds() {
    return this.get('/kinds');
  }
  listJobs(projectId) {
    return this.get(`/projects/${projectId}/jobs?limit=200`);
  }
  readJob(id) {
    return this.get(`/jobs/${id}`);
  }
  createJob(projectId, kind, params) {
    return this.post(`/projects/${projectId}/jobs`, { kind, params });
  }
  cancelJob(id) {
    return this.post(`/jobs/${id}/cancel`);
  }
  jobLog(id, after) {
    return this.get(`/jobs/${id}/log${after ? `?after=${after}` : ''}`);
  }
  listArtifacts(jobId) {
    return this.get(`/jobs/${jobId}/artifacts?limit=200`);
  }
  artifactContent(id) {
    return this.bytes(`/artifacts/${id}`);
  }
  eventsUrl(jobId) {
    return `${this.base}/jobs/${jobId}/events`;
  }

  /**
   * Uploads a file as the raw request body.
   * @param {number} projectId
   * @param {string} kind  scan | bundle | problem | calibration | material
   * @param {File | Blob} file
   * @param {string} name
   * @param {(fraction: number) => void} [onProgress]
   * @returns {Promise<object>} the stored File
   */
  upload(projectId, kind, file, name, onProgress = () => {}) {
    const url = `${this.base}/projects/${projectId}/files?kind=${encodeURIComponent(kind)}&name=${encodeURIComponent(name)}`;
    return new Promise((resolve, reject) => {
      const xhr = new XMLHttpRequest();
      xhr.open('POST', url);
      xhr.setRequestHeader('Authorization', `Bearer ${this.token}`);
      xhr.setRequestHeader('Content-Type', contentTypeFor(name));
      xhr.upload.onprogress = (event) => {
        if (event.lengthComputable) onProgress(event.loaded / event.total);
      };
      xhr.onerror = () => reject(new ApiError(0, { detail: 'network error during upload', code: 'network' }));
      xhr.onload = () => {
        let body;
        try {
          body = JSON.parse(xhr.responseText);
        } catch {
          body = { detail: xhr.statusText };
        }
        if (xhr.status >= 200 && xhr.status < 300) {
          onProgress(1);
          resolve(body);
        } else reject(new ApiError(xhr.status, body));
      };
      xhr.send(file);
    });
  }
}

/** The upload Content-Type the service accepts for a file name (docs/api.md, Files). */
export function contentTypeFor(name) {
  const lower = name.toLowerCase();
  if (lower.endsWith('.zip')) return 'application/zip';
  if (lower.endsWith('.json')) return 'application/json';
  if (lower.endsWith('.csv')) return 'text/csv';
  return 'application/octet-stream';
}

/** The file kind a dropped file most likely is, from its name. */
export function guessKind(name) {
  const lower = name.toLowerCase();
  if (lower.endsWith('.zip')) return 'bundle';
  if (lower.endsWith('.json')) return 'problem';
  if (lower.endsWith('.csv')) return 'material';
  return 'scan';
}

/** A file name the service accepts: letters, digits and ._- only, no leading dot, at most 128. */
export function safeFileName(name) {
  const cleaned = name
    .replace(/[^A-Za-z0-9._-]+/g, '_')
    .replace(/^\.+/, '')
    .replace(/\.\.+/g, '.');
  return cleaned.slice(-128) || 'upload';
}
