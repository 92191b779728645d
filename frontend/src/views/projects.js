/**
 * Projects page: list, create, rename and delete the user's projects.
 */
import { describeError, formatTime, h, messageBox } from '../ui.js';

export const name = 'projects';

export async function render(app) {
  app.frame(null);
  const message = messageBox('projects-message');
  const list = h('ul', { class: 'project-list', dataset: { testid: 'project-list' } });
  const nameInput = h('input', {
    id: 'new-project-name',
    name: 'name',
    required: true,
    maxlength: 200,
    placeholder: 'e.g. Ada, left profile',
  });
  const createMessage = messageBox('create-project-message');

  async function refresh() {
    const projects = await app.api.listProjects();
    list.replaceChildren(
      ...(projects.length ? projects.map(item) : [h('li', { class: 'empty' }, 'No projects yet: create one above.')]),
    );
  }

  function item(project) {
    const li = h('li', { dataset: { projectId: String(project.id) } });
    const show = () =>
      li.replaceChildren(
        h('a', { href: `#/projects/${project.id}/files`, class: 'project-name' }, project.name),
        h('span', { class: 'muted' }, ` created ${formatTime(project.created_at)}`),
        h(
          'span',
          { class: 'actions' },
          h('button', { onclick: edit, 'aria-label': `Rename ${project.name}` }, 'Rename'),
          h('button', { class: 'danger', onclick: remove, 'aria-label': `Delete ${project.name}` }, 'Delete'),
        ),
      );
    const edit = () => {
      const input = h('input', { value: project.name, 'aria-label': 'New project name', required: true });
      const err = messageBox('rename-message');
      li.replaceChildren(
        h(
          'form',
          {
            class: 'inline',
            onsubmit: async (event) => {
              event.preventDefault();
              try {
                Object.assign(project, await app.api.renameProject(project.id, input.value.trim()));
                show();
              } catch (error) {
                err.show(describeError(error), 'error');
              }
            },
          },
          input,
          h('button', { type: 'submit', class: 'primary' }, 'Save'),
          h('button', { type: 'button', onclick: show }, 'Cancel'),
          err,
        ),
      );
      input.focus();
      input.select();
    };
    const remove = async () => {
      if (!confirm(`Delete project "${project.name}" with all its files and results?`)) return;
      try {
        await app.api.deleteProject(project.id);
        await refresh();
        message.show(`Deleted "${project.name}".`, 'ok');
      } catch (error) {
        message.show(describeError(error), 'error');
      }
    };
    show();
    return li;
  }

  const form = h(
    'form',
    {
      class: 'inline',
      onsubmit: async (event) => {
        event.preventDefault();
        createMessage.show('');
        try {
          const project = await app.api.createProject(nameInput.value.trim());
          location.hash = `#/projects/${project.id}/files`;
        } catch (error) {
          createMessage.show(describeError(error), 'error');
          nameInput.focus();
        }
      },
    },
    h('label', { for: 'new-project-name' }, 'New project'),
    nameInput,
    h('button', { type: 'submit', class: 'primary' }, 'Create project'),
    createMessage,
  );

  app.main.append(h('section', { class: 'card' }, h('h1', {}, 'Projects'), form, message, list));
  await refresh();
}
