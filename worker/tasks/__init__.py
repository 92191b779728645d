"""Celery glue: job steps load inputs from blob storage, call an engine entry point, mirror its progress
into the database and store its outputs. No numerics here, and nothing but ids through Redis."""
