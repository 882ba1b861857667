"""Drivers and the command line: ``fleet-rl`` (one experiment, or a sweep), ``fleet-rl reproduce``
(the paper), ``fleet-rl fleet`` (the fleet study), and the job driver under both.

* :mod:`~fleet_rl.drivers.cli`: the ``fleet-rl`` command (also ``python -m fleet_rl``);
* :mod:`~fleet_rl.drivers.jobs`: launching runs as subprocesses, with a record of each;
* :mod:`~fleet_rl.drivers.reproduce`: the whole paper in one command, and its report;
* :mod:`~fleet_rl.drivers.fleet_study`: every fleet strategy, and the fleet report.
"""
