"""Run a fleet experiment: ``python scripts/run.py +experiment=NAME [overrides]`` (see fleet_rl.fleet.cli)."""

from fleet_rl.fleet.cli import main

if __name__ == "__main__":
    main()
