"""The simulation driver: one Scene, one backend, a step counter, and the observers of a run.

    sim = Simulation(scene)          # backend from scene.options.backend unless given
    sim.run(steps=1000)              # or sim.run(until=0.05)
    st = sim.state()                 # NumPy arrays ordered by particle id, plus step and time

Observers (snapshot writers, progress) are called every `every` steps with the simulation; the driver
checks the state before any observer sees it, so nothing unstable is ever written.
"""
from __future__ import annotations

import math
import time as _time

import numpy as np

from .backends import backend_class
from .config import Scene
from .deferred import Deferred
from .errors import ConfigError
from .model import Model, initial_arrays


def _whole(x) -> bool:
    """An integer (or a float with an integer value), not a boolean."""
    if isinstance(x, (bool, np.bool_)):
        return False
    return isinstance(x, (int, np.integer)) or (isinstance(x, (float, np.floating)) and float(x).is_integer())


class Driver:
    """What every driver shares: the step counter, time, and `run` with its observers.

    A subclass sets `scene`, `model`, `step`, `wall_time` and implements `_advance(nsteps)`."""
    restored = None          # after a restart, how the state was restored when that is worth saying

    @property
    def dt(self) -> float:
        return self.model.dt

    @property
    def time(self) -> float:
        return self.step * self.model.dt

    @property
    def n(self) -> int:
        return len(self.scene.particles)

    def device_rows(self) -> dict:
        """A backend's own buffers that a checkpoint adds to raw_state() for a bit-exact restart on the
        same backend; none here (Simulation: its backend's; MultiDomainSimulation: its CUDA ranks' images)."""
        return {}

    def steps_until(self, t_end: float) -> int:
        return max(0, int(math.ceil(t_end / self.model.dt - 1e-9)) - self.step)

    def _advance(self, nsteps: int) -> None:
        raise NotImplementedError

    def run(self, steps: int | None = None, until: float | None = None, observers=(), chunk: int = 100,
            progress: bool = False):
        """Advance `steps` steps, or up to time `until`; call each observer (every, fn) on schedule."""
        if (steps is None) == (until is None):
            raise ValueError("give exactly one of steps or until")
        if steps is not None and not (_whole(steps) and steps >= 0):
            raise ConfigError("steps", steps, "must be an integer >= 0")
        if until is not None and not math.isfinite(until):
            raise ConfigError("until", until, "must be a finite time [s]")
        for every, _ in observers:
            if not (_whole(every) and every >= 1):
                raise ConfigError("observers: every", every, "must be an integer >= 1 (steps between calls)")
        observers = [(int(every), fn) for every, fn in observers]
        total = int(steps) if steps is not None else self.steps_until(until)
        end = self.step + total
        bar = None
        if progress:
            from .progress import ProgressBar
            bar = ProgressBar(total, self.n, self.model.dt)
        try:
            while self.step < end:
                nxt = end
                for every, _ in observers:
                    nxt = min(nxt, (self.step // every + 1) * every)
                nxt = min(nxt, self.step + chunk)
                t0 = _time.perf_counter()
                done = nxt - self.step
                self._advance(done)
                self.wall_time += _time.perf_counter() - t0
                self.step = nxt
                if bar:
                    bar.update(done, self.time)
                for every, fn in observers:
                    if self.step % every == 0:
                        fn(self)
        finally:
            if bar:
                bar.close()
        return self

    def state_deferred(self) -> Deferred:
        """state() as it is now, as a Deferred; backends that can copy now and finish later (on the
        snapshot writer's thread) do so, the others compute it at once."""
        return Deferred.ready(self.state())

    def kinetic_energy(self) -> float:
        """Translational + rotational kinetic energy of the state() velocities."""
        return sum(self.kinetic_energy_parts())

    def kinetic_energy_parts(self) -> tuple[float, float]:
        """(translational, rotational) kinetic energy, summed where the particles are (a GPU sums on the
        device, without copying the state out)."""
        return self.backend.kinetic_energy()


class Simulation(Driver):
    def __init__(self, scene: Scene, backend: str | None = None, _raw: dict | None = None, _step: int = 0):
        self.scene = scene
        self.model = Model.from_scene(scene)
        self.backend_name = backend or scene.options.backend
        cls = backend_class(self.backend_name)
        self.backend = cls(self.model, initial_arrays(scene))
        self.step = int(_step)
        if _raw is None:
            self.backend.prime()
        else:
            self.backend.load_raw_state(_raw)
        self.wall_time = 0.0

    def _advance(self, nsteps: int) -> None:
        self.backend.advance(nsteps, self.step)

    def state(self) -> dict:
        out = self.backend.state()
        out["step"], out["time"] = self.step, self.time
        return out

    def state_deferred(self) -> Deferred:
        finish, step, time = self.backend.state_deferred(), self.step, self.time

        def done():
            out = finish()
            out["step"], out["time"] = step, time
            return out
        return Deferred(done, finish.wait)     # (wait: for the copies only, a job dropped unwritten)

    def contacts(self) -> dict:
        return self.backend.contacts()

    def raw_state(self) -> dict:
        return self.backend.raw_state()

    def device_rows(self) -> dict:
        """The backend's own buffers for a bit-exact restart on the same backend ({} when raw_state is
        all it needs)."""
        return self.backend.device_rows()
