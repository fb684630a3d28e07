"""How far the bike can recover, and how far each strategy does (pure cores, no ROS).

See docs/recoverability.md. :mod:`.physical`: the rest problem (CasADi) and the physical
limit; :mod:`.closed`: closed-loop cases, input delay, the recovery criterion and a
strategy's limit; :mod:`.sensed`: the offline closed loop with IMU sensing; :mod:`.regions`:
regions of attraction and the design view; :mod:`.bisection`; :mod:`.tasks`: the work as
plain descriptions for worker processes.
"""
