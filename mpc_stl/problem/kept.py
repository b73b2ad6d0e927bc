"""What problems of one structure share within a thread: the last few values built, by key.

A study's variants, and every later problem of a run, have the NLP structure of the first:
its built NLP and its solver are kept so that they are built once per thread (CasADi's
functions and IPOPT's calls are not shared across threads).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Hashable
from typing import Generic, TypeVar

V = TypeVar("V")


class Kept(Generic[V]):
    """The last ``size`` values kept under their keys, one store per thread (the least
    recently used is dropped)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._local = threading.local()

    def _store(self) -> OrderedDict:
        return self._local.__dict__.setdefault("store", OrderedDict())

    def get(self, key: Hashable) -> V | None:
        """The value kept under ``key`` in this thread (now the most recently used), or None."""
        store = self._store()
        if key in store:
            store.move_to_end(key)
        return store.get(key)

    def keep(self, key: Hashable, value: V) -> V:
        """Keep ``value`` under ``key`` in this thread; returns it."""
        store = self._store()
        store[key] = value
        store.move_to_end(key)
        while len(store) > self.size:
            store.popitem(last=False)
        return value
