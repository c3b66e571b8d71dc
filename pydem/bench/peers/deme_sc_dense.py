"""Peer baseline: DEM-Engine (deme wheel) on sc-dense; prints particle-steps/s.

Usage on the GPU machine: deme-run.sh BUNDLE N_SIDE STEPS (it sets the paths this script needs).

Scene "sc-dense": n^3 spheres d=1 mm, rho=2500, simple cubic lattice spacing 0.995 d (6 contacts each),
closed box with walls at 0 and n*a, gravity -9.81, mu=0.5, CoR=0.5 (Hertz-Mindlin, DEM-Engine's default,
E=1e7 Pa, dt=2 us: the same lattice and contacts as pydem/bench/scenes.py, another contact law).
Writes deme_N.json into $OUT if set, else /tmp.
"""
import math, os, sys, time, json
import numpy as np
n_side = int(sys.argv[1]) if len(sys.argv) > 1 else 100
steps = int(sys.argv[2]) if len(sys.argv) > 2 else 2000
t0 = time.time()
import deme
print("deme", deme.__version__, "import_s", round(time.time() - t0, 2), flush=True)
r = 0.5e-3; rho = 2500.0; m = rho * 4 / 3 * math.pi * r**3
sp = 0.995 * 2 * r
L = n_side * sp
rng = np.random.default_rng(1)
g = (np.arange(n_side) + 0.5) * sp - L / 2
X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
pos = np.stack([X.ravel(), Y.ravel(), Z.ravel() + L / 2], 1)
N = len(pos)
s = deme.DEMSolver([0])
s.SetVerbosity("ERROR")
mat = s.LoadMaterial({"E": 1e7, "nu": 0.3, "CoR": 0.5, "mu": 0.5, "Crr": 0.0})
s.InstructBoxDomainDimension([-L / 2, L / 2], [-L / 2, L / 2], [0, L])
s.InstructBoxDomainBoundingBC("all", mat)
tpl = s.LoadSphereType(m, r, mat)
t0 = time.time()
batch = s.AddClumps(tpl, pos.tolist())
print("add_s", round(time.time() - t0, 2), flush=True)
# Hertz contact time for E=1e7: choose dt ~ t_c/50 estimated at 1 m/s impact
dt = 2e-6
s.SetInitTimeStep(dt)
s.SetGravitationalAcceleration([0, 0, -9.81])
s.SetMaxVelocity(5.0)
t0 = time.time(); s.Initialize(); init_s = time.time() - t0
print("init_s", round(init_s, 1), flush=True)
s.DoDynamicsThenSync(200 * dt)
t0 = time.time(); s.DoDynamicsThenSync(steps * dt); el = time.time() - t0
res = {"peer": "DEM-Engine " + deme.__version__, "N": N, "steps": steps, "dt": dt, "wall_s": el,
       "particle_steps_per_s": N * steps / el, "init_s": init_s}
print(json.dumps(res), flush=True)
out = os.environ.get("OUT", "/tmp")
with open(os.path.join(out, f"deme_{N}.json"), "w") as f: json.dump(res, f)
