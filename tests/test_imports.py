"""The package stays light: importing it registers the patrols by name and loads nothing
else, so a user of the reward alone does not pay for torch or the physics engine."""

import subprocess
import sys


def _modules_after(statement: str) -> set[str]:
    code = f"import sys; {statement}; print(' '.join(sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_import_reward_needs_neither_torch_nor_pymunk():
    loaded = _modules_after("import patrolbook.reward")
    assert "cv2" in loaded and "numpy" in loaded
    assert not {"torch", "pymunk", "patrolbook.env", "patrolbook.repro"} & loaded


def test_import_patrolbook_registers_both_patrols_and_loads_the_rest_on_use():
    loaded = _modules_after("import patrolbook, gymnasium as gym; "
                            "assert {patrolbook.ENV_ID, patrolbook.ENV_ID_V1} <= set(gym.registry)")
    assert "torch" not in loaded and "patrolbook.env" not in loaded
    loaded = _modules_after("import patrolbook; patrolbook.repro; patrolbook.PatrolAisleEnv")
    assert {"patrolbook.repro", "patrolbook.env", "torch"} <= loaded
