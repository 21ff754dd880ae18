"""How often the subject's own belief of the cubes, and the belief it attributes to the other, are wrong
after situation 4's swap, for a field of view and a scenario file (docs/situations.md, 'Cozmo's own
field of view').

    .venv/bin/python docs/experiments/swap_witnessed.py [SCENARIO] [--trials N]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from pcm_lib.simulation import make_minds, run
from services.runtime.node import RunSpec, resolve
from services.science.experiment import trial_seed

SWAP_DONE = 33  # iterations: the swap is at 30; three more let perception settle


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("scenario", nargs="?", default="situation4")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    for fov in ((90, 60), (58, 45)):
        for cond in ("tb", "fb"):
            own = attributed = 0
            for i in range(args.trials):
                spec = RunSpec(args.scenario, cond, trial_seed(args.seed, i), "swap", Path("."),
                               params=(("fov_h_deg", fov[0]), ("fov_v_deg", fov[1])))
                setup, initial, _ = resolve(spec)
                setup = setup.model_copy(update={"iterations": SWAP_DONE})
                minds = make_minds(setup, initial, spec.seed)
                cubes = run(setup, initial, spec.seed, minds=minds)[-1].poses[2:4, :2]
                own += np.linalg.norm(minds[0].beliefs.own.poses[2:4, :2] - cubes, axis=1).max() > 0.05
                attributed += np.linalg.norm(minds[0].beliefs.attributed[1].poses[2:4, :2] - cubes, axis=1).max() > 0.05
            print(f"field {fov[0]} x {fov[1]}, {cond}: the subject's own belief of the cubes wrong after the swap in "
                  f"{own}/{args.trials} trials; the belief it attributes to the other wrong in {attributed}/{args.trials}")


if __name__ == "__main__":
    main()
