"""Watch or evaluate a zoo run, RECAP included: ``python enjoy.py --algo recap --env RecapReach-v0 -f logs``."""

import pathlib
import sys

from sb3_recap.zoo import prepare_zoo_arguments

CONFIG_FOLDER = pathlib.Path(__file__).resolve().parent / "zoo_configs"  # the default -conf <algo>.yml


def main(argv: list[str] | None = None) -> None:
    arguments = prepare_zoo_arguments(sys.argv[1:] if argv is None else argv, CONFIG_FOLDER)
    # enjoy takes no config file: drop the -conf that prepare_zoo_arguments adds for training
    if "-conf" in arguments:
        index = arguments.index("-conf")
        del arguments[index : index + 2]
    from rl_zoo3.enjoy import enjoy

    sys.argv = [sys.argv[0], *arguments]
    enjoy()


if __name__ == "__main__":
    main()
