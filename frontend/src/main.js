/**
 * Entry point of the browser app: the session (token), the hash router and the page frame.
 *
 * Each route is one view module (`views/*.js`) exporting `render(ctx, params) -> cleanup?`. The
 * previous view's cleanup runs before the next one renders, which is where viewers free their GPU
 * buffers and streams close. `window.facecloning` exposes the live objects for end-to-end tests.
 */
import { ApiClient } from './api.js';
import { h } from './ui.js';
import * as signin from './views/signin.js';
import * as projects from './views/projects.js';
import * as files from './views/files.js';
import * as jobs from './views/jobs.js';
import * as jobMonitor from './views/jobMonitor.js';
import * as viewerView from './views/viewerView.js';
import * as actuation from './views/actuation.js';
import { ProjectContext } from './projectContext.js';

const TOKEN_KEY = 'facecloning.token';

const routes = [
  [/^#\/signin$/, signin, false],
  [/^#\/projects$/, projects, true],
  [/^#\/projects\/(\d+)(?:\/files)?$/, files, true],
  [/^#\/projects\/(\d+)\/jobs$/, jobs, true],
  [/^#\/projects\/(\d+)\/jobs\/(\d+)$/, jobMonitor, true],
  [/^#\/projects\/(\d+)\/viewer(?:\?(.*))?$/, viewerView, true],
  [/^#\/projects\/(\d+)\/actuation$/, actuation, true],
];

const app = {
  api: null,
  user: null,
  project: null,
  cleanup: null,
  main: document.getElementById('main'),
  crumbs: document.getElementById('crumbs'),
  whoami: document.getElementById('whoami'),

  signIn(token, user) {
    localStorage.setItem(TOKEN_KEY, token);
    this.api = new ApiClient(token);
    this.user = user;
    this.showUser();
  },

  signOut() {
    localStorage.removeItem(TOKEN_KEY);
    this.api = null;
    this.user = null;
    this.project = null;
    this.showUser();
    location.hash = '#/signin';
  },

  showUser() {
    this.whoami.replaceChildren(
      ...(this.user
        ? [
            h('span', {}, `signed in as ${this.user.name}`),
            ' ',
            h('button', { class: 'link', onclick: () => this.signOut() }, 'Sign out'),
          ]
        : []),
    );
  },

  /** The context of a project page (bundle cache, name), kept while the user stays in that project. */
  async projectContext(id) {
    if (!this.project || this.project.id !== id) this.project = new ProjectContext(this.api, id);
    await this.project.load();
    return this.project;
  },

  /** Breadcrumbs and, inside a project, its section tabs. */
  frame(project, section) {
    const parts = [h('a', { href: '#/projects' }, 'Projects')];
    if (project) {
      parts.push(' › ', h('span', { class: 'crumb-project' }, project.name));
      const tabs = [
        ['files', 'Files'],
        ['jobs', 'Jobs'],
        ['viewer', 'Viewer'],
        ['actuation', 'Actuation'],
      ];
      parts.push(
        h(
          'span',
          { class: 'tabs', role: 'tablist' },
          ...tabs.map(([key, label]) =>
            h(
              'a',
              {
                href: `#/projects/${project.id}/${key}`,
                role: 'tab',
                class: key === section ? 'tab active' : 'tab',
                'aria-selected': String(key === section),
              },
              label,
            ),
          ),
        ),
      );
    }
    this.crumbs.replaceChildren(...parts);
  },

  async route() {
    const hash = location.hash || '#/projects';
    if (this.cleanup) {
      try {
        this.cleanup();
      } catch (error) {
        console.error(error);
      }
      this.cleanup = null;
    }
    const match = routes.map(([re, view, auth]) => [re.exec(hash), view, auth]).find(([m]) => m);
    if (!match) {
      location.hash = '#/projects';
      return;
    }
    const [m, view, needsAuth] = match;
    if (needsAuth && !this.api) {
      location.hash = '#/signin';
      return;
    }
    this.main.replaceChildren();
    this.main.dataset.view = view.name;
    try {
      const cleanup = await view.render(this, m.slice(1));
      this.cleanup = typeof cleanup === 'function' ? cleanup : null;
    } catch (error) {
      if (error.status === 401) {
        this.signOut();
        return;
      }
      this.main.replaceChildren(
        h('p', { class: 'message error', role: 'alert' }, `Could not open this page: ${error.message}`),
      );
    }
    this.main.focus({ preventScroll: true });
  },
};

window.facecloning = app;

async function start() {
  const token = localStorage.getItem(TOKEN_KEY);
  if (token) {
    const api = new ApiClient(token);
    try {
      app.signIn(token, await api.me());
    } catch {
      localStorage.removeItem(TOKEN_KEY);
    }
  }
  window.addEventListener('hashchange', () => app.route());
  await app.route();
}

start();
