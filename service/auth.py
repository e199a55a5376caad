"""Bearer-token authentication.

When a token is configured (``DIBBLE_TOKEN`` in the service's environment) every
API endpoint except ``GET /health`` requires ``Authorization: Bearer <token>``.
Without one the service is open, which is why it binds 127.0.0.1 by default.
"""
from __future__ import annotations

import hmac
import os

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

TOKEN_ENV = "DIBBLE_TOKEN"

_bearer = HTTPBearer(auto_error=False, description="the service's DIBBLE_TOKEN")


def token_from_env() -> str | None:
    """The configured token, or None when ``DIBBLE_TOKEN`` is unset or empty."""
    return os.environ.get(TOKEN_ENV) or None


def token_matches(expected: str, given: str | None) -> bool:
    """Constant-time comparison of a presented token with the expected one."""
    if not given:
        return False
    return hmac.compare_digest(expected.encode(), given.encode())


def require_token(
    request: Request,
    credentials: HTTPAuthorizationCredentials | None = Depends(_bearer),
) -> None:
    """FastAPI dependency: 401 unless the request carries the configured token."""
    expected = request.app.state.config.token
    if expected is None:
        return
    given = credentials.credentials if credentials is not None else None
    if not token_matches(expected, given):
        raise HTTPException(
            status_code=status.HTTP_401_UNAUTHORIZED,
            detail=f"missing or wrong bearer token: send 'Authorization: Bearer <token>' "
                   f"with the service's {TOKEN_ENV}",
            headers={"WWW-Authenticate": "Bearer"},
        )
