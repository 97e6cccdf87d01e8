"""The leg loop on its own: the 200 Hz body tick, the gait engine and the servo driver on one
side of a small typed interface (:mod:`.messages`), the supervisor side (router, component,
estimator, line keeping, rotor assist, calibration) on the other, each with a watchdog.

:class:`.host.LoopHost` speaks for the body, :class:`.proxy.BodyProxy` is the body as the
supervisor side sees it, :mod:`.legs` runs them in two processes (the robot) or one thread
(the lockstep runner).
"""
