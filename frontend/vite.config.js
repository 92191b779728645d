// Vite builds the app into dist/ (served by the backend in the embedded setup); vitest runs the
// unit tests in Node: the modules they cover (colours, mesh decoding, stream) need no DOM.
import { defineConfig } from 'vite';

export default defineConfig({
  base: './',
  build: { outDir: 'dist', emptyOutDir: true, chunkSizeWarningLimit: 1024 },
  // `npx vite` during development: the API (make serve) answers under /api on the same origin.
  server: { port: 5173, proxy: { '/api': process.env.FACECLONING_API_URL || 'http://127.0.0.1:8000' } },
  test: { include: ['tests/unit/**/*.test.js'], environment: 'node' },
});
