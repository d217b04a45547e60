"""Robot backends with one interface (:class:`sage_jax.runtime.backends.base.RobotBackend`).

``ur5`` (:mod:`.ur5`, the only module that imports ur_rtde) and ``sim`` (:mod:`.sim`, a simulated
task env).  Import the one you need; this package imports neither.
"""
