"""The co-pilot: its protocol (``base``), risk monitor, gate, CasADi MPC and fallbacks.

The only package of the testbed that imports casadi (``control.mpc``). Import the
modules themselves (``testbed.control.copilot``): this file imports nothing, so that the
protocol (``control.base``) loads without casadi.
"""
