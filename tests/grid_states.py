"""A small state file in the anchors' format, for the benchmark and pair-pass tests."""
import numpy as np


def grid_state_file(path, spacing, seed, velocity_sd=0.1):
    """400 spheres of diameters uniform in [0.6, 0.66] mm on a 10 x 10 x 4 grid of ``spacing``
    [m] (closer than 0.66 mm: squeezed), velocities normal with ``velocity_sd`` [m/s], written as
    the anchors are (header with N and L, rows ``id x y z d vx vy vz wx wy wz``); returns ``path``."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(np.arange(10), np.arange(10), np.arange(4), indexing="ij"), -1).reshape(-1, 3)
    pos = (g + 0.5) * spacing
    d = rng.uniform(0.6e-3, 0.66e-3, len(g))
    vel = rng.normal(0, velocity_sd, (len(g), 3))
    rows = [f"{k + 1} {p[0]:.17g} {p[1]:.17g} {p[2]:.17g} {dk:.17g} {v[0]:.17g} {v[1]:.17g} {v[2]:.17g} 0 0 0"
            for k, (p, dk, v) in enumerate(zip(pos, d, vel))]
    path.write_text(f"# spheres on a grid N={len(g)} L={10 * spacing!r}\n" + "\n".join(rows) + "\n")
    return path
