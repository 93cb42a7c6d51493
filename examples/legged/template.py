"""A legged robot's problem file: copy it, fill in your robot, run it by path.

    periodic-ocp solve my_robot.py --out gait.npz       # the builder's recipe
    periodic-ocp simulate gait.npz --problem my_robot.py --noise-scale 0.1
    periodic-ocp plot gait.npz --problem my_robot.py

docs/legged.md explains every field; the names below are examples (ANYmal's).
"""

from periodic_ocp.legged import (Actuation, Base, ContactPoint, Cost, Fall, Gait, Ground, Height, LeggedSpec,
                                 Ranges, problem_module)

LEGS = ("LF", "LH", "RF", "RH")

SPEC = LeggedSpec(
    name="my_robot",
    robot="anymal",                              # an example-robot-data name, a URDF path, or a pinocchio.Model
    base=Base("planar",                          # the sagittal plane: x, z and pitch of the base
              locked={f"{leg}_HAA": 0.0 for leg in LEGS}),   # joints out of the plane, frozen
    contacts=tuple(ContactPoint(f"{leg}_FOOT", f"{leg}_FOOT") for leg in LEGS),  # (name, frame)
    standing={"LF_HFE": 0.7, "LF_KFE": -1.0, "RF_HFE": 0.7, "RF_KFE": -1.0,   # the standing pose (rad);
              "LH_HFE": -0.7, "LH_KFE": 1.0, "RH_HFE": -0.7, "RH_KFE": 1.0},  # knees bend as they do here
    actuation=Actuation(gain=20.0, tau=0.025, damping=0.5, sigma=3.0),  # N m per activation, s, N m s/rad
    ground=Ground(friction=1.0),
    ranges=Ranges(),                             # the URDF's joint limits; Ranges(limits={joint: (lo, hi)})
    cost=Cost(speed=0.4, speed_weight=10.0,      # the target speed (m/s)
              height=Height("base", weight=10.0, target="standing"),
              posture={"pitch": 0.0}, posture_weight=1.0, effort=0.01, friction_work=0.05),
    fall=Fall(frame="base"),                     # fallen: the base under half its standing height
    mirror=(("LF_", "RF_"), ("LH_", "RH_")),     # one ring is half a stride, left and right swapped
    gait=Gait("trot"),                           # the start's footfalls: trot, pace, walk; bound, pronk
    N=40, period=0.25)                           # (the last two with mirror=()); nodes and period (s)

make_problem, solve_plan = problem_module(SPEC)
