/**
 * Sign-in page: the user pastes the API token they were given (`facecloning admin create-user`).
 */
import { ApiClient } from '../api.js';
import { h, messageBox } from '../ui.js';

export const name = 'signin';

export function render(app) {
  app.frame(null);
  const input = h('input', {
    id: 'token',
    name: 'token',
    type: 'password',
    autocomplete: 'current-password',
    required: true,
    'aria-describedby': 'token-message',
    size: 48,
  });
  const message = messageBox('signin-message');
  message.id = 'token-message';
  const form = h(
    'form',
    {
      class: 'card narrow',
      onsubmit: async (event) => {
        event.preventDefault();
        const token = input.value.trim();
        if (!token) {
          message.show('Enter your API token.', 'error');
          return;
        }
        message.show('Signing in…');
        try {
          const user = await new ApiClient(token).me();
          app.signIn(token, user);
          location.hash = '#/projects';
        } catch (error) {
          message.show(
            error.status === 401 ? 'This token is not valid (unknown or revoked).' : `Sign-in failed: ${error.message}`,
            'error',
          );
          input.focus();
        }
      },
    },
    h('h1', {}, 'Sign in'),
    h('label', { for: 'token' }, 'API token'),
    input,
    message,
    h('button', { type: 'submit', class: 'primary' }, 'Sign in'),
    h(
      'p',
      { class: 'hint' },
      'An administrator creates your account and token with ',
      h('code', {}, 'facecloning admin create-user NAME'),
      '.',
    ),
  );
  app.main.append(form);
  input.focus();
}
