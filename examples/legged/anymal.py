"""ANYmal (example-robot-data) trotting in the sagittal plane: the abduction joints locked."""

from periodic_ocp.legged import Base, ContactPoint, Cost, Fall, Height, LeggedSpec, problem_module

LEGS = ("LF", "LH", "RF", "RH")
STANDING = {"LF_HFE": 0.7, "LF_KFE": -1.0, "RF_HFE": 0.7, "RF_KFE": -1.0,   # example-robot-data's q0
            "LH_HFE": -0.7, "LH_KFE": 1.0, "RH_HFE": -0.7, "RH_KFE": 1.0}

SPEC = LeggedSpec(
    name="anymal", robot="anymal",
    base=Base("planar", locked={f"{leg}_HAA": 0.0 for leg in LEGS}),
    contacts=tuple(ContactPoint(f"{leg}_FOOT", f"{leg}_FOOT") for leg in LEGS),
    cost=Cost(speed=0.4, speed_weight=10.0, height=Height("base", weight=10.0, target="standing"),
              posture={"pitch": 0.0}, posture_weight=1.0, effort=0.01, friction_work=0.05),
    fall=Fall(frame="base"),
    mirror=(("LF_", "RF_"), ("LH_", "RH_")),
    standing=STANDING, N=40, period=0.25)

make_problem, solve_plan = problem_module(SPEC)
