"""Uncertainty-aware trajectory prediction (Huang et al., ICRA 2019).

The only package of the testbed that imports torch (networks, mixture head, training,
the trained model). Import the modules themselves: this file imports nothing, so that
the numpy-only parts (``basis``, ``odometry``, ``arbiter``, ``protocol``) load without
torch.
"""
