"""API keys and roles. Keys are held only as SHA-256 digests; a caller is identified by its key's digest."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Literal

Role = Literal["client", "admin"]


def key_digest(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


@dataclass(frozen=True)
class Principal:
    digest: str
    role: Role

    @property
    def is_admin(self) -> bool:
        return self.role == "admin"


class KeyRing:
    def __init__(self, client_keys: list[str], admin_keys: list[str]):
        self._roles: dict[str, Role] = {key_digest(k): "client" for k in client_keys}
        self._roles.update({key_digest(k): "admin" for k in admin_keys})

    def lookup(self, key: str | None) -> Principal | None:
        if not key:
            return None
        digest = key_digest(key)
        role = self._roles.get(digest)
        return None if role is None else Principal(digest, role)
