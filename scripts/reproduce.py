"""Reproduce the paper: ``python scripts/reproduce.py [--quick] [--trials K] [--out DIR] [KEY=VALUE ...]``,
the same as ``fleet-rl reproduce`` (see fleet_rl.drivers.reproduce)."""

from fleet_rl.drivers.reproduce import main

if __name__ == "__main__":
    main(prog="python scripts/reproduce.py")
