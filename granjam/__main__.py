"""`python -m granjam`: the list of the granjam commands, each with its one-line description."""

import sys

from granjam.cli import command_list


def main() -> int:
    print(command_list("granjam"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
