"""Bolt (example-robot-data), a biped with point feet, walking in the sagittal plane: the
abduction joints locked. N = 60 (h = 5 ms): at N = 40 a landing foot sank 2.7 % of the leg in
its first step; the clearance term lifts the swing foot (at 1.4 cm it slid 6 % of the step)."""

from periodic_ocp.legged import (Actuation, Base, Clearance, ContactPoint, Cost, Fall, Gait, Height, LeggedSpec,
                                 Ranges, problem_module)

LEGS = ("FL", "FR")
STANDING = {"FL_HFE": 0.785, "FL_KFE": -1.571, "FR_HFE": 0.785, "FR_KFE": -1.571}   # example-robot-data's q0

SPEC = LeggedSpec(
    name="bolt", robot="bolt",
    base=Base("planar", locked={f"{leg}_HAA": 0.0 for leg in LEGS}),
    contacts=tuple(ContactPoint(f"{leg}_FOOT", f"{leg}_FOOT") for leg in LEGS),
    standing=STANDING,
    actuation=Actuation(gain=2.5, damping=0.05, sigma=1.0),
    ranges=Ranges(limits={f"{leg}_KFE": (-3.0, -0.15) for leg in LEGS}, from_model=False, stiffness=20.0),
    cost=Cost(speed=0.3, speed_weight=10.0, height=Height("base_link", weight=10.0, target="standing"),
              posture={"pitch": 0.0}, posture_weight=1.0, effort=0.01, friction_work=0.05, clearance=Clearance()),
    fall=Fall(frame="base_link"),
    mirror=(("FL_", "FR_"),),
    gait=Gait("walk"),
    N=60, period=0.3)

make_problem, solve_plan = problem_module(SPEC)
