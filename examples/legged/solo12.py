"""Solo-12 (example-robot-data) trotting in the sagittal plane: the abduction joints locked. The
clearance term lifts the swing feet: without it they shuffled 6 mm up, sliding 5.05 % of the step
over a stance."""

from periodic_ocp.legged import (Actuation, Base, Clearance, ContactPoint, Cost, Fall, Gait, Height, LeggedSpec,
                                 Ranges, problem_module)

LEGS = ("FL", "FR", "HL", "HR")
STANDING = {"FL_HFE": 0.8, "FL_KFE": -1.6, "FR_HFE": 0.8, "FR_KFE": -1.6,   # example-robot-data's q0
            "HL_HFE": -0.8, "HL_KFE": 1.6, "HR_HFE": -0.8, "HR_KFE": 1.6}
# the URDF's limits are +-10 rad: keep each knee bent its own way
KNEES = {f"{leg}_KFE": (-3.0, -0.15) if leg[0] == "F" else (0.15, 3.0) for leg in LEGS}

SPEC = LeggedSpec(
    name="solo12", robot="solo12",
    base=Base("planar", locked={f"{leg}_HAA": 0.0 for leg in LEGS}),
    contacts=tuple(ContactPoint(f"{leg}_FOOT", f"{leg}_FOOT") for leg in LEGS),
    standing=STANDING,
    actuation=Actuation(gain=2.5, damping=0.05, sigma=1.0),   # Solo's motors give about 2.7 N m
    ranges=Ranges(limits=KNEES, from_model=False, stiffness=20.0),
    cost=Cost(speed=0.4, speed_weight=10.0, height=Height("base_link", weight=10.0, target="standing"),
              posture={"pitch": 0.0}, posture_weight=1.0, effort=0.01, friction_work=0.05, clearance=Clearance()),
    fall=Fall(frame="base_link"),
    mirror=(("FL_", "FR_"), ("HL_", "HR_")),
    gait=Gait("trot"),
    N=40, period=0.25)

make_problem, solve_plan = problem_module(SPEC)
