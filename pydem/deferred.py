"""A value copied now and finished later: a snapshot's state, taken on the stepping thread and put in
id order (or its contact forces worked out) on the writer's thread.

    d = Deferred(finish, wait)    # d() -> the value; d.wait() waits only for the copies it depends on
    d = Deferred.ready(value)     # a value already there (nothing to wait for)

`wait` exists for a job dropped unwritten: its device-to-host copies must still land before their
pinned buffers go back to the pool.
"""
from __future__ import annotations


class Deferred:
    def __init__(self, finish, wait=None):
        self._finish = finish
        self._wait = wait

    @classmethod
    def ready(cls, value) -> "Deferred":
        return cls(lambda: value)

    def __call__(self):
        return self._finish()

    def wait(self) -> None:
        if self._wait is not None:
            self._wait()
