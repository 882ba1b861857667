"""Run a fleet experiment: ``python scripts/run.py +experiment=NAME [overrides]`` (see fleet_rl.drivers.cli)."""

from fleet_rl.drivers.cli import main

if __name__ == "__main__":
    main()
