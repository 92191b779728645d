"""facecloning backend: the FastAPI service (users, projects, scans, heads, materials, jobs, results)."""
