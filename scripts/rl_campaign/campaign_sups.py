from supervisors.rl import RLSupervisor

ROOT = "results/rl_campaign"


def _cls(name):
    class Sup(RLSupervisor):
        def __init__(self):
            super().__init__(f"{ROOT}/{name}/model.zip")

    Sup.__name__ = name.replace(".", "").replace("_", "")
    return Sup


LagC01 = _cls("lag_c0.1")
LagC03 = _cls("lag_c0.3")
Unconstrained = _cls("unconstrained")
Shield = _cls("shield")
