"""HyQ (example-robot-data) trotting in the sagittal plane: the abduction joints locked. With the
builder's range springs (400 N m/rad) and N = 40, the gait flung a hind leg 0.41 rad past its
range and the stance feet sank 2.1 % of the leg: stiffer springs and N = 60 (h = 4.2 ms)."""

from periodic_ocp.legged import (Actuation, Base, ContactPoint, Cost, Fall, Gait, Height, LeggedSpec,
                                 Ranges, problem_module)

LEGS = ("lf", "lh", "rf", "rh")
STANDING = {"lf_hfe_joint": 0.75, "lf_kfe_joint": -1.5, "rf_hfe_joint": 0.75, "rf_kfe_joint": -1.5,  # q0
            "lh_hfe_joint": -0.75, "lh_kfe_joint": 1.5, "rh_hfe_joint": -0.75, "rh_kfe_joint": 1.5}

SPEC = LeggedSpec(
    name="hyq", robot="hyq",
    base=Base("planar", locked={f"{leg}_haa_joint": 0.0 for leg in LEGS}),
    contacts=tuple(ContactPoint(f"{leg}_foot", f"{leg}_foot") for leg in LEGS),
    standing=STANDING,
    actuation=Actuation(gain=100.0, sigma=3.0),   # 87 kg: about a quarter of 150 N m per unit activation
    ranges=Ranges(stiffness=2000.0),              # the URDF's limits, fenced for an 87 kg robot
    cost=Cost(speed=0.5, speed_weight=10.0, height=Height("base_link", weight=10.0, target="standing"),
              posture={"pitch": 0.0}, posture_weight=1.0, effort=0.01, friction_work=0.05),
    fall=Fall(frame="base_link"),
    mirror=(("lf_", "rf_"), ("lh_", "rh_")),
    gait=Gait("trot"),
    N=60, period=0.25)

make_problem, solve_plan = problem_module(SPEC)
