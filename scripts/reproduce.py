"""Reproduce the paper: ``python scripts/reproduce.py [--quick] [--trials K] [--out DIR] [KEY=VALUE ...]``
(see fleet_rl.fleet.reproduce)."""

from fleet_rl.fleet.reproduce import main

if __name__ == "__main__":
    main()
