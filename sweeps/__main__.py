"""`python -m sweeps`: the list of the sweeps commands, each with its one-line description."""

import sys

from granjam.cli import command_list


def main() -> int:
    print(command_list("sweeps"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
