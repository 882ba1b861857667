"""The fleet experiment's results: ``python scripts/fleet.py [--trials K] [--jobs J] [--out DIR] [KEY=VALUE ...]``,
the same as ``fleet-rl fleet`` (see fleet_rl.drivers.fleet_study)."""

from fleet_rl.drivers.fleet_study import main

if __name__ == "__main__":
    main(prog="python scripts/fleet.py")
