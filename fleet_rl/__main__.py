"""``python -m fleet_rl ...``: the ``fleet-rl`` command (:mod:`fleet_rl.drivers.cli`)."""

from fleet_rl.drivers.cli import main

main()
