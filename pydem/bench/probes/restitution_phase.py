"""Restitution error of an isolated equal-sphere collision against the start phase, dt = t_c/div with div
whole or not (NumPy backend, float64). Prints mean and max |e_measured/e - 1| over 12 start phases."""
import math, warnings
import numpy as np
from pydem import Domain, Material, Options, Particles, Scene, Simulation
from pydem.physics import beta_from_restitution, contact_time
warnings.simplefilter("ignore")
R, K, RHO = 5e-4, 1000.0, 2500.0
M = RHO * 4 / 3 * math.pi * R ** 3

def restitution(e, div, gap, est):
    me = M / 2
    tc = contact_time(K, 2 * beta_from_restitution(e) * math.sqrt(me * K), me)
    p = Particles(position=[[-(R + gap / 2), 0, 0], [R + gap / 2, 0, 0]], radius=R,
                  velocity=[[1.0, 0, 0], [-1.0, 0, 0]])
    sim = Simulation(Scene(p, materials=[Material(density=RHO, k=K, restitution=e)],
                           domain=Domain((-0.02,) * 3, (0.02,) * 3), dt=tc / div,
                           options=Options(velocity_estimate=est)))
    steps = int((gap / 2 + 2 * tc) / sim.dt) + 5      # approach + contact + margin: apart by then
    sim.run(steps=steps)
    x = sim.state()["position"][:, 0]
    assert x[1] - x[0] > 2 * R
    v = sim.state()["velocity"][:, 0]
    return (v[1] - v[0]) / 2 / e - 1

if __name__ == "__main__":
  for est in ("extrapolated2", "extrapolated", "half_step"):
    for e in (0.5, 0.1):
        for div in (50, 50.37, 200, 200.37, 800.37):
            errs = np.abs([restitution(e, div, g, est) for g in np.linspace(2e-5, 2.6e-5, 12)])
            print(f"{est:13s} e={e} dt=t_c/{div:<7g} mean|err| {errs.mean():.2e}  max {errs.max():.2e}", flush=True)
