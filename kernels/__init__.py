"""Custom Warp kernels, one topic per module: PD control, observations, termination.

Installed as ``anyskill.kernels``; import the modules you need (``from anyskill.kernels import
pd_control``) so importing the package compiles nothing.
"""
