"""The one place the service reads its configuration from the environment.

`Settings` (pydantic-settings) holds every knob of the API and the workers: where data lives, which
database and Redis to use, limits and timeouts. Nothing else in `backend/` or `worker/tasks/` reads
`os.environ`. Outside development the default secret key is refused, so a deployment cannot run with
a key that is published in this repository.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

DEVELOPMENT_SECRET_KEY = "development-only-secret-key-do-not-deploy"
REPO_ROOT = Path(__file__).resolve().parents[2]


class Settings(BaseSettings):
    """Service configuration; environment variables are the field names prefixed `FACECLONING_`,
    except `DATABASE_URL` and `REDIS_URL`, which keep their conventional names."""

    model_config = SettingsConfigDict(env_prefix="FACECLONING_", extra="ignore", populate_by_name=True)

    environment: str = "development"
    secret_key: str = DEVELOPMENT_SECRET_KEY
    data_dir: Path = Path("var")
    database_url: str | None = Field(default=None, validation_alias="DATABASE_URL")
    redis_url: str = Field(default="redis://127.0.0.1:6379/0", validation_alias="REDIS_URL")
    host: str = "127.0.0.1"
    port: int = 8000
    max_upload_mb: float = 200.0
    # An API token stops working this many days after it was issued (0: never); a user makes a new
    # one with POST /api/users/me/tokens and revokes old ones.
    token_lifetime_days: float = Field(default=90.0, ge=0.0)
    # What an upload may make the API read. A zip is refused from its central directory, before any
    # member is decompressed, when it declares more than `max_zip_members` members, more than
    # `max_unzipped_mb` in all, or a ratio above `max_zip_ratio` (a real bundle's OBJ and VTU text
    # deflates 3-10×; 1 MB of zeros deflates 1000×); members are then read in chunks that stop at
    # their declared size, since headers can lie. A JSON member is parsed only under `max_json_mb`.
    max_zip_members: int = 1000
    max_unzipped_mb: float = 512.0
    max_zip_ratio: float = 100.0
    max_json_mb: float = 16.0
    # A bundle's geometry check (the engine's check_bundle: surfaces, links, the actuator fit) runs in
    # a process of its own with these limits, so no upload can take the API's memory or time. The
    # small test bundle needs ~100 MB and 3 s (most of it imports); past a limit the upload is a 422.
    bundle_check_memory_mb: float = Field(default=2048.0, gt=0)
    bundle_check_time_limit_s: float = Field(default=120.0, gt=0)
    # CSVs are read row by row: at most this many rows, each cell at most this many characters.
    max_csv_rows: int = 200_000
    max_csv_cell_chars: int = 1000
    # Work one job may ask for: steps (poses) per job, and load steps per simulation problem.
    max_job_steps: int = 256
    max_load_steps: int = 10_000
    # Tetrahedra of one mesh a job may compute on (an uploaded problem's or bundle's VTU, counted from
    # its header at upload; any mesh again on the worker before it is solved). The 9 mm demo skin has
    # ~7.7k tets, so a 3 mm one about 27 times that (~210k): twice that room.
    max_tets: int = Field(default=500_000, ge=1)
    # Per-user quotas: the bytes a user's projects hold (uploads and job artifacts; an upload past it
    # is a 413, and so is a new job once results fill it) and their queued or running jobs (a 429
    # until one ends). The defaults leave room for one person's projects and a few jobs waiting behind
    # each other; a deployment sets them to its disk and its number of workers.
    max_user_stored_mb: float = Field(default=10240.0, gt=0)
    max_user_unfinished_jobs: int = Field(default=8, ge=1)
    # A step is tried at most this many times: one whose worker died (killed, out of memory, past its
    # hard time limit) is requeued until then, and then fails its job with that reason, so one poison
    # step cannot take out every worker in turn.
    max_step_attempts: int = 3
    # A step that finds the disk full (ENOSPC, EDQUOT) is a fault of the service, not of its input:
    # it is requeued (1, 2, 4, ... s later, at most 60 s) this many times, not counted as an attempt,
    # and then fails its job saying so.
    disk_full_retries: int = Field(default=5, ge=0)
    # Celery's time limits per job kind, in seconds (the soft limit fails the step with a clear
    # reason; the hard one, `time_limit_grace_s` later, kills a step stuck in native code).
    # Kinds not named get `default_time_limit_s`.
    time_limits_s: dict[str, float] = Field(
        default_factory=lambda: {"simulate": 3600.0, "simulate-pose": 3600.0, "errors": 600.0}
    )
    default_time_limit_s: float = 6 * 3600.0
    # One item of a step's batch that a helping worker computes (worker/tasks/spread.py): past it the
    # helper gives the item back and is free again; the step computes the item under its own limit.
    spread_item_time_limit_s: float = Field(default=1800.0, gt=0)
    time_limit_grace_s: float = 60.0
    cors_origins: str = "http://localhost:5173,http://127.0.0.1:5173"
    auto_migrate: bool = True
    # A running subtask refreshes its heartbeat this often; one silent for `stale_after_s` is taken
    # as lost (its worker was killed) and requeued by any live worker's recovery loop. Generous, because
    # a native call that holds the GIL also silences the heartbeat thread; a false takeover is safe (the
    # old owner's results are refused) but wastes the work.
    heartbeat_s: float = 1.0
    stale_after_s: float = 120.0
    recovery_interval_s: float = 5.0
    # A queued step whose message has not been picked up for this long is sent again (a Redis that
    # restarted without persistence loses its queue); duplicates are harmless, claims are atomic.
    lost_message_after_s: float = 900.0
    # Longer than the longest job, so Redis never redelivers a message whose task is still running;
    # lost work is recovered earlier, from the database heartbeats, by the recovery loop.
    visibility_timeout_s: int = 12 * 3600
    # Unreferenced blobs are collected by one worker's recovery loop this often (0: only by
    # `facecloning admin gc`), those younger than blob_gc_min_age_s kept (an unfinished job's).
    blob_gc_interval_s: float = Field(default=6 * 3600.0, ge=0)
    blob_gc_min_age_s: float = Field(default=3600.0, ge=0)
    progress_min_interval_s: float = 0.2
    # Progress events kept per job (the newest; state and log events are all kept): at one every
    # 0.2 s per step, 10,000 are the last ~30 minutes of a one-step job.
    max_job_progress_events: int = Field(default=10_000, ge=10)
    frontend_dist: Path = REPO_ROOT / "frontend" / "dist"

    @model_validator(mode="after")
    def _refuse_default_secret(self) -> Settings:
        if self.environment != "development" and self.secret_key == DEVELOPMENT_SECRET_KEY:
            raise ValueError(
                "FACECLONING_SECRET_KEY must be set to a private value when "
                f"FACECLONING_ENVIRONMENT={self.environment!r} (the default key is for development only)"
            )
        if len(self.secret_key) < 16:
            raise ValueError("FACECLONING_SECRET_KEY must be at least 16 characters")
        return self

    @property
    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'facecloning.db').resolve()}"

    @property
    def blob_dir(self) -> Path:
        return self.data_dir / "blobs"

    @property
    def checkpoint_dir(self) -> Path:
        return self.data_dir / "checkpoints"

    @property
    def scratch_dir(self) -> Path:
        return self.data_dir / "scratch"

    @property
    def exchange_dir(self) -> Path:
        """Where a running step and the workers helping it swap items and results (tasks/spread.py)."""
        return self.data_dir / "exchange"

    @property
    def max_upload_bytes(self) -> int:
        return int(self.max_upload_mb * 1024 * 1024)

    @property
    def max_user_stored_bytes(self) -> int:
        return int(self.max_user_stored_mb * 1024 * 1024)

    @property
    def max_unzipped_bytes(self) -> int:
        return int(self.max_unzipped_mb * 1024 * 1024)

    @property
    def max_json_bytes(self) -> int:
        return int(self.max_json_mb * 1024 * 1024)

    def time_limit_s(self, kind: str) -> float:
        """The soft time limit of a step of job kind `kind`."""
        return float(self.time_limits_s.get(kind, self.default_time_limit_s))

    @property
    def cors_origin_list(self) -> list[str]:
        return [origin.strip() for origin in self.cors_origins.split(",") if origin.strip()]


@lru_cache
def get_settings() -> Settings:
    """The process-wide settings, read from the environment once."""
    return Settings()
