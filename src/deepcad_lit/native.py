"""The compiled (numba) kernels of the package, each loaded once a process: a module of
compiled loops that its owner builds and checks on first use, or None -- the owner then takes
its torch path, with the same results -- where numba cannot be imported or compile, the check
fails, or ``DEEPCAD_LIT_NATIVE=0`` forces torch everywhere. The standard library only: the
kernel modules themselves import numba, and only when a :class:`NativeKernel` loads them.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from types import ModuleType

#: ``DEEPCAD_LIT_NATIVE=0`` (or false, no) in the environment: the torch paths everywhere.
NATIVE_ENV = "DEEPCAD_LIT_NATIVE"


def disabled() -> bool:
    """True where ``DEEPCAD_LIT_NATIVE`` is 0 / false / no: the torch paths are forced."""
    return os.environ.get(NATIVE_ENV, "1").strip().lower() in ("0", "false", "no")


class NativeKernel:
    """One compiled kernel, loaded by ``build`` (which imports it, compiles or loads it from
    numba's disk cache, checks it, and returns the module; any exception means it is not to
    be used) the first time :meth:`get` is called, by one thread at a time."""

    def __init__(self, build: Callable[[], ModuleType]):
        self.build = build
        self.lock = threading.Lock()
        self.tried = False
        self.module: ModuleType | None = None
        self.reason: str | None = None          # why not (None while in use, or before a try)
        self.seconds: float | None = None       # what the load took (None: not loaded)

    def get(self) -> ModuleType | None:
        """The kernel module, or None (:attr:`reason` says why)."""
        if self.tried:
            return self.module
        with self.lock:
            if self.tried:
                return self.module
            try:
                if disabled():
                    raise RuntimeError(f"disabled by {NATIVE_ENV}=0")
                t0 = time.perf_counter()
                self.module = self.build()
                self.seconds = time.perf_counter() - t0
            except Exception as e:    # any failure to build means: use the torch path
                self.module, self.reason = None, str(e) or type(e).__name__
            self.tried = True
            return self.module

    def reset(self) -> None:
        """Forget the last load (a test that changes the environment loads again)."""
        with self.lock:
            self.tried, self.module, self.reason, self.seconds = False, None, None, None


def import_kernel(importer: Callable[[], ModuleType]) -> ModuleType:
    """``importer()`` (an import of a numba kernel module), its ImportError said as numba's."""
    try:
        return importer()
    except ImportError as e:
        raise RuntimeError(f"numba cannot be imported ({e})") from e


__all__ = ["NativeKernel", "NATIVE_ENV", "disabled", "import_kernel"]
