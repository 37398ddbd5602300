"""``testbed bench``: every performance figure of the project, measured on this machine.

- :mod:`testbed.bench.loop`: closed-loop real-time factor and per-stage tick latency,
  against raw libsumo stepping of the same traffic.
- :mod:`testbed.bench.sensors`: the sensor suite with and without cameras.
- :mod:`testbed.bench.predictor`: the online predictor.
- :mod:`testbed.bench.battery`: battery throughput and parallel efficiency.
- :mod:`testbed.bench.mpc`: the MPC solvers; :mod:`testbed.bench.envs`: the environments.
- :mod:`testbed.bench.machine`: the ``machine`` entry every bench JSON starts with.
"""
