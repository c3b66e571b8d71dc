"""Binary collision at mass ratio 1000 (radius ratio 10, e = 0.5), 9 start phases around gap = r: the
known open finding (docs/accuracy.md). PYTHONPATH=. python pydem/bench/probes/restitution_mass_ratio.py"""
import math, warnings
import numpy as np
from pydem import Domain, Material, Particles, Scene, Simulation
from pydem.physics import beta_from_restitution, contact_time
warnings.simplefilter("ignore")
r1, r2, K, e = 5e-4, 5e-3, 1000.0, 0.5
m1, m2 = [2500 * 4 / 3 * math.pi * r ** 3 for r in (r1, r2)]
me = m1 * m2 / (m1 + m2)
tc = contact_time(K, 2 * beta_from_restitution(e) * math.sqrt(me * K), me)
for div in (70.7, 70, 200.37):
    errs = []
    for gap in np.linspace(0.9, 1.1, 9) * r1:
        p = Particles(position=[[0, 0, 0], [r1 + r2 + gap, 0, 0]], radius=[r1, r2], velocity=[[1.0, 0, 0], [0, 0, 0]])
        sim = Simulation(Scene(p, materials=[Material(k=K, restitution=e)], domain=Domain((-0.05,)*3, (0.05,)*3), dt=tc/div))
        sim.run(steps=int((gap + 3 * tc * 1.0) / sim.dt) + 10)
        v = sim.state()["velocity"][:, 0]
        errs.append(abs((v[1] - v[0]) / 1.0 / e - 1))
    print(f"t_c/{div}: mean {np.mean(errs):.2e} max {np.max(errs):.2e}")
