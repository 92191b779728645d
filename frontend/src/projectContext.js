/**
 * What the pages of one project share: its row, its files, and its bundle read once.
 *
 * The bundle zip is downloaded and unpacked at most once per version (file id), because the viewer
 * and the actuation panel both need its meshes and head definition.
 */
import { Bundle } from './bundle.js';

export class ProjectContext {
  /**
   * @param {import('./api.js').ApiClient} api
   * @param {number} id
   */
  constructor(api, id) {
    this.api = api;
    this.id = id;
    this.project = null;
    this.files = [];
    this.bundleCache = null;
  }

  get name() {
    return this.project ? this.project.name : `project ${this.id}`;
  }

  async load() {
    [this.project, this.files] = await Promise.all([this.api.readProject(this.id), this.api.listFiles(this.id)]);
    return this;
  }

  async refreshFiles() {
    this.files = await this.api.listFiles(this.id);
    return this.files;
  }

  filesOf(kind) {
    return this.files.filter((f) => f.kind === kind);
  }

  /** The newest bundle file row, or null. */
  get bundleFile() {
    const bundles = this.filesOf('bundle');
    return bundles.length ? bundles.reduce((a, b) => (a.id > b.id ? a : b)) : null;
  }

  /** The newest bundle, unpacked; null when the project has none. */
  async bundle() {
    const file = this.bundleFile;
    if (!file) return null;
    if (!this.bundleCache || this.bundleCache.fileId !== file.id) {
      const bytes = await this.api.fileContent(file.id);
      this.bundleCache = { fileId: file.id, bundle: new Bundle(bytes) };
    }
    return this.bundleCache.bundle;
  }
}
