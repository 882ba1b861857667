"""The fleet experiment's results: ``python scripts/fleet.py [--trials K] [--jobs J] [--out DIR] [KEY=VALUE ...]``
(see fleet_rl.fleet.fleet_results)."""

from fleet_rl.fleet.fleet_results import main

if __name__ == "__main__":
    main()
