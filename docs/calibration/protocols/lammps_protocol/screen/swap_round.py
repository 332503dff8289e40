"""The screen's swap (fit_protocols(screen_swaps=1)) on the forces-only
LAMMPS fit, run as its second round alone: fit_forces.json ended at
gamma 91.988, mu 0.36798 with member 3 failing the screen there; the swap
keeps the members that pass (1, 2, 4, 6, 7), adds the first pool packing
that passes there and is not a member (0), and goes on from that estimate.
This runs exactly that round (the same groups, start, iteration and
bootstrap), without rerunning round 0 (49 min).

    python swap_round.py S.h5 swap_round.json
"""
import json
import sys
import time

from jaxgran.calibration.emulator import emulator_posterior
from jaxgran.calibration.protocol_fit import fit_protocols
from jaxgran.calibration.protocol_targets import read_protocol_target

t0 = time.time()
end = json.load(open("fit_forces_cli.json"))
target = read_protocol_target(sys.argv[1])
res = fit_protocols(target, names=("gamma", "mu"), init=end["estimate"],
                    seeds=[1, 2, 4, 6, 7, 0], overrides=[("K", 0.0), ("half_step_dashpot", 1)],
                    stats={"steady": ("force_x_mean",)}, iterations=6, screen=0.1,
                    box=end["box"], verbose=True)
info = res.as_json()
info.pop("evaluations")
info["emulator"] = emulator_posterior(res, res.box)
truth = dict(gamma=96.99484522385713, mu=0.4)
info["truth"] = truth
info["error_rel"] = {k: res.estimate[k] / truth[k] - 1 for k in truth}
info["command"] = "python swap_round.py S.h5 swap_round.json"
info["script_wall_s"] = time.time() - t0
json.dump(info, open(sys.argv[2], "w"), indent=1, default=float)
print(json.dumps({k: info[k] for k in ("estimate", "interval_95", "error_rel", "warnings")}))
