"""The ramp-merge simulator's public API, gathered from the modules that hold each job.

Scene (``V = 13`` vehicle slots, :mod:`merge_env.sim.state`): slot 0 the host on the ramp lane, slot 1
the target in the merge lane approaching from behind, slot 2 the target's front vehicle, slots 3-4
two merge-lane vehicles ahead of the front, slots 5-6 two merge-lane vehicles behind the target,
slots 7-12 six vehicles in the next main lane. Each main lane's first vehicle follows a virtual
leader standing for the downstream bottleneck (:mod:`merge_env.sim.drivers`).

Public API:

* :func:`sample_scenarios` -> ``(SimState, SimParams)`` for a list of seeds (one generator per
  seed, so a scenario does not depend on the others in its batch): :mod:`merge_env.sim.sampling`
  (draws declared in :mod:`merge_env.sim.draws`, seeding in :mod:`merge_env.sim.seeding`).
* :func:`sim_step` -> next :class:`SimState` (driver models, dynamics and bookkeeping in the
  kernel :func:`merge_env.sim.kernels.sim_step_kernel`), with optional overrides of actions
  (policy-controlled agents) and kinematics (logged vehicles): :mod:`merge_env.sim.step`, the
  types in :mod:`merge_env.sim.scenario`, the kernel packing in :mod:`merge_env.sim.packing`.
* :func:`simulate_case`, :func:`simulate_cases` -> :class:`merge_env.tracks.Case` objects:
  :mod:`merge_env.sim.cases`.
* :func:`branch` -> counterfactual roll-outs of ``K`` host plans from one state:
  :mod:`merge_env.sim.branching`.

Code inside the project imports from those modules; this one re-exports their public names for
users.
"""

from merge_env.sim.branching import BranchResult, branch, host_override, plan_kinematics
from merge_env.sim.cases import MAX_TIME, POST_MERGE, ROLE_SLACK, simulate_case, simulate_cases
from merge_env.sim.packing import (
    drivers_from_blocks,
    kernel_args,
    kernel_consts,
    params_from_blocks,
    state_blocks,
)
from merge_env.sim.sampling import N_VEHICLES, SCENE_LEADERS, sample_scenarios
from merge_env.sim.scenario import (
    COOP_DECEL,
    INTRUDE,
    N_NOISE,
    SIGNAL_SPEED,
    SIGNAL_TIME,
    Override,
    SimParams,
    SimState,
)
from merge_env.sim.step import geometric_host_mode, sim_step

__all__ = [
    "COOP_DECEL",
    "INTRUDE",
    "MAX_TIME",
    "N_NOISE",
    "N_VEHICLES",
    "POST_MERGE",
    "ROLE_SLACK",
    "SCENE_LEADERS",
    "SIGNAL_SPEED",
    "SIGNAL_TIME",
    "BranchResult",
    "Override",
    "SimParams",
    "SimState",
    "branch",
    "drivers_from_blocks",
    "geometric_host_mode",
    "host_override",
    "kernel_args",
    "kernel_consts",
    "params_from_blocks",
    "plan_kinematics",
    "sample_scenarios",
    "sim_step",
    "simulate_case",
    "simulate_cases",
    "state_blocks",
]
