"""The EV3 robot's constants, declared once (SI units, REP-103).

The geometry and body of the thesis's LEGO EV3 robot (56 mm education-set wheels) and the
EV3 large motor's numbers that several layers default to: the agent config
(``agents/config.py``), the rigid-body model (``coordinator/dynamics.py``), the simulated
plant (``sim/plant.py``), the ev3dev backend and the benchmarks all read them from here.

Brick-side module: Python 3.5 compatible, standard library only.
"""

#: wheel radius, m (56 mm diameter wheels)
WHEEL_RADIUS_M = 0.028
#: distance between the two wheels' contact points, m
WHEEL_SEPARATION_M = 0.118
#: radius of the disc round the axle's midpoint that holds the whole robot (the EV3
#: driving base is about 20 cm across), m: what the safety filter keeps apart
BODY_RADIUS_M = 0.10
#: total mass of the thesis robot, kg
MASS_KG = 0.5
#: yaw moment of inertia of the thesis robot about its centre of mass, kg m^2
INERTIA_KGM2 = 0.0025
#: encoder counts per revolution of the large (and medium) motor's output shaft
#: (``count_per_rot`` in sysfs)
COUNT_PER_ROT = 360
#: no-load speed of the large motor at 100 % duty (9 V), rad/s
NO_LOAD_SPEED_RADPS = 17.0
#: the agents' default wheel-speed limit (both wheels are scaled together above it), rad/s
MAX_WHEEL_SPEED_RADPS = 15.0
