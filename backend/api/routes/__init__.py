"""One router per resource; `backend.main` mounts them all under `/api`."""
