"""Train the data-driven omega mapping for ``attributes="data-driven"`` on streamed env features.

    python scripts/train_env_mapping.py --out models/env_mapping [--task hetero] [--quick]

Writes OUT/mapping.pt and OUT/fd_rho.pt; use them as config mapping_path and fd1_path.
"""

import argparse
import json
from pathlib import Path

from gsom_env.envs.mapping_data import train_env_mapping


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--task", default="hetero")
    ap.add_argument("--quick", action="store_true", help="2 envs x 1 episode, short trainings")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    kw = dict(num_envs=2, episodes=1, fd_epochs=1500, mapping_epochs=600) if a.quick else {}
    print(json.dumps(train_env_mapping(a.out, task=a.task, seed=a.seed, **kw), indent=1))


if __name__ == "__main__":
    main()
