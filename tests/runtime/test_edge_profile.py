"""The edge profile: an agent process for the common case (CPIH among boxes in 2D) imports
neither SciPy nor matplotlib, nor (where libsodium signs) ``cryptography``, through its whole
path from start-up to many update steps and signatures; the general route (3D, balls) still
loads SciPy when it needs it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from cpih_net.wire.signing import write_bundles

ROOT = Path(__file__).resolve().parents[2]

PROGRAM = """
import json, sys
import numpy as np
import agents.cli, agents.behaviour, agents.runtime, agents.faults
from cpih_net.sim.engine import rule_for
from cpih_net.sim.scenario import load_scenario
from cpih_net.sim.step import agent_step

scenario = load_scenario(sys.argv[1])
rule = rule_for(scenario)
rng = np.random.default_rng(0)
outcomes = []
for trial in range(200):
    values = rng.uniform(0, 40, (6, {dim}))
    if trial % 3 == 0:
        values[5] = rng.standard_normal({dim}) * 10.0 ** rng.integers(3, 300)  # an outlier
    out = agent_step(rule, values[0], values, 0, sizes=[{size}] * 6, kind="{kind}", alpha=0.5)
    outcomes.append(out.target is not None)
from cpih_net.wire.signing import KeyRing, Signer, _sodium
signer = Signer.load(sys.argv[2], 1)
ring = KeyRing.load(sys.argv[2])
ring.verify(1, b"round", signer.sign(b"round"))
heavy = {{"scipy", "matplotlib", "tqdm", "cryptography"}}
loaded = sorted({{m.split(".")[0] for m in sys.modules}} & heavy)
if _sodium() is None:  # without libsodium the signatures need cryptography (OpenSSL)
    loaded.remove("cryptography")
print(json.dumps({{"loaded": loaded, "moved": sum(outcomes)}}))
"""


def _modules_after_steps(tmp_path: Path, dim: int, kind: str, size: float) -> dict[str, object]:
    scenario = tmp_path / "s.toml"
    scenario.write_text(f'name = "edge"\nagents = 6\ndim = {dim}\nrounds = 5\n'
                        f'[imprecision]\nkind = "{kind}"\nsize = {size}\n[rule]\nname = "cpih"\n')
    code = PROGRAM.format(dim=dim, kind=kind, size=size)
    keys = tmp_path / "keys"
    write_bundles(keys, [1])
    done = subprocess.run([sys.executable, "-c", code, str(scenario), str(keys / "1")], cwd=ROOT,
                          capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr
    result: dict[str, object] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def test_a_2d_box_agent_never_loads_scipy_or_matplotlib(tmp_path: Path) -> None:
    result = _modules_after_steps(tmp_path, 2, "box", 0.5)
    assert result["loaded"] == []
    assert int(result["moved"]) > 0  # the steps really computed safe points (not all empty)


def test_the_general_route_still_loads_scipy_when_it_needs_it(tmp_path: Path) -> None:
    result = _modules_after_steps(tmp_path, 3, "ball", 0.5)
    assert result["loaded"] == ["scipy"]
