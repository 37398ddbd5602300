"""Non-camera sensors: CAN bus, IMU, GNSS, the past-trajectory buffer and sensor faults.

Each sensor model measures one instant (noise, bias, quantisation) with a seeded
``numpy.random.Generator`` it is given; ``suite.SensorSuite`` owns timing (rates, latency
delay lines), the past trajectory, and applies the faults of ``faults.py``.
"""
