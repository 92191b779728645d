"""API tokens: generated with `secrets`, shown once, stored as an HMAC-SHA256 under the secret key.

Tokens carry 256 bits of randomness, so a keyed hash (rather than a slow password hash) is enough and
keeps every request's lookup a single indexed query.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets

TOKEN_PREFIX = "fc_"


def new_token() -> str:
    return TOKEN_PREFIX + secrets.token_urlsafe(32)


def hash_token(token: str, secret_key: str) -> str:
    return hmac.new(secret_key.encode(), token.encode(), hashlib.sha256).hexdigest()
