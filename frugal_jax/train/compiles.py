"""XLA compilations, counted and timed: what a run compiled and how long compiling took.

JAX reports every tracing, lowering and backend compilation through :mod:`jax.monitoring`
with the name of the function compiled. :class:`CompileLog` collects those reports while it is
active, so a training loop can tell its compile time from its run time and count how many
programs its step needed (one per set of shapes and static arguments). A program read back from
the persistent compilation cache still counts, with the time the read took.
"""

from __future__ import annotations

import threading

from jax import monitoring

#: the events that together are the cost of compiling a program
COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration",
                  "/jax/core/compile/backend_compile_duration")
BACKEND_EVENT = COMPILE_EVENTS[-1]

_active: list["CompileLog"] = []
_lock = threading.Lock()
_listening = False


def _listener(event: str, seconds: float, **kwargs) -> None:
    if event in COMPILE_EVENTS and _active:
        with _lock:
            for log in _active:
                log.events.append((event, kwargs.get("fun_name"), float(seconds)))


class CompileLog:
    """Records the compilations that happen while it is entered (it may be entered many times).

    Attributes:
        events: (event, function name, seconds) of every trace, lowering and backend compile.
    """

    def __init__(self):
        self.events: list[tuple[str, str | None, float]] = []

    def __enter__(self) -> "CompileLog":
        global _listening
        with _lock:
            if not _listening:  # one listener for the process; it forwards to the active logs
                monitoring.register_event_duration_secs_listener(_listener)
                _listening = True
            _active.append(self)
        return self

    def __exit__(self, *exc) -> None:
        with _lock:
            _active.remove(self)

    @property
    def seconds(self) -> float:
        """Seconds spent tracing, lowering and compiling."""
        return sum(s for _, _, s in self.events)

    def programs(self, name: str | None = None) -> int:
        """Backend compilations (programs built), of functions called ``name`` or of all.
        (JAX names a jitted function's programs ``jit(<name>)``.)"""
        names = (name, f"jit({name})")
        return sum(1 for e, f, _ in self.events if e == BACKEND_EVENT and (name is None or f in names))
