"""The generic yaw stability controller of the paper's section 4.2 (pure code).

Upper level: nominal yaw rate and side slip (21)-(24), a Kalman estimate of the side
slip on the single-track model (1), the corrective yaw moment M = K e (25) with K from a
speed-scheduled gain table, activation with hysteresis and the motor torque decision.
Lower level: the braked wheel from Table 2 and its brake torque from (26)/(27). The
simulated production ESP and the gateway's ``ysc.mode = "generic"`` run the same code.
"""
