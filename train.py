"""Train with rl-baselines3-zoo, RECAP included: ``python train.py --algo recap --env RecapReach-v0 [rl_zoo3 flags]``.

Every rl_zoo3 flag works (``-n``, ``--seed``, ``-f``, ``--eval-freq``, ``-P``, ``-tb``, ``-params``, ``-optimize``,
``--storage``, ``--vec-env subproc``...), and ``--vec-env ray``: the robots in Ray actors, on the
cluster of ``RAY_ADDRESS`` or a local Ray (``--vec-env ray-compiled``: stepped through Ray Compiled Graphs).
Without ``-conf`` the file ``zoo_configs/<algo>.yml`` is used.
"""

import pathlib
import sys

from sb3_recap.zoo import prepare_zoo_arguments

CONFIG_FOLDER = pathlib.Path(__file__).resolve().parent / "zoo_configs"  # the default -conf <algo>.yml


def main(argv: list[str] | None = None) -> None:
    arguments = prepare_zoo_arguments(sys.argv[1:] if argv is None else argv, CONFIG_FOLDER)
    from rl_zoo3.train import train

    sys.argv = [sys.argv[0], *arguments]
    train()


if __name__ == "__main__":
    main()
