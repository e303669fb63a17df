#!/usr/bin/env python3
"""Time one MPC step of PETS in mbrl-lib, sized like our planner bench.

The reference point for `transam bench planner`: mbrl-lib's own
`TrajectoryOptimizerAgent.act()` (PyTorch, CPU), on the planner of the paper
"TRANS-AM: Transfer Learning by Aggregating Dynamics Models for Soft Robotic Assembly"
(docs/reference.md, "Hyper-parameters" and "Anchor figures"):

  * task sizes of the simulated cell: state D = 8, action A = 3 in [-1, 1];
  * planning horizon 3, population 300, 5 optimiser iterations; CEM keeps a third of
    the population (100 elites), momentum 0.1, truncated-normal sampling;
  * dynamics: 5-member ensembles of deterministic 3-layer ReLU MLPs (hidden H) that
    predict state deltas from normalised inputs; one particle per sample by default,
    each propagated through a random member every step (TS1).

mbrl-lib has no TRANS-AM. The cost of a target model with K sources is emulated by
evaluating K + 1 ensembles per step (`--models K+1`: K frozen sources plus the
auxiliary one) and combining their predictions per state dimension with a (K+1)×D
weight matrix, which is what the aggregated model computes. The weights only shape the
prediction, not the work, so they stay at a fixed start (the mean of the sources, the
auxiliary row at 1).

`--optimizer icem` and `--optimizer mppi` swap the CEM for mbrl-lib's iCEM and MPPI with
the settings of its example configs (pets_icem_cartpole.yaml, pets_mppi_halfcheetah.yaml),
at the horizon and iteration count above; `--set KEY=VALUE` overrides one of them, under
the names of `transam --optimizer` (population, iterations, elite_ratio, gamma, ...).

Install (a venv; pin mbrl, an unpinned "mbrl" can resolve to an unrelated 0.0.1 package):

    pip install torch "mbrl==0.2.0" gymnasium && pip install "hydra-core>=1.3" "omegaconf>=2.3"

client/planner/bench/side_by_side.py does this once and runs this script alternately
with ours. Output: one line for people, then the median seconds per act() as the last
line (what side_by_side.py reads); with --json the last line is a JSON object instead.
"""
import argparse
import json
import math
import statistics
import time

import gymnasium as gym
import numpy as np
import omegaconf
import torch

import mbrl.models as models
import mbrl.planning as planning

STATE_DIM = 8  # [p_wrs, p_btm, p_grp, p_peg], 2D each
ACTION_DIM = 3  # [v_X, v_Y, ω]
PEG = slice(6, 8)  # p_peg: the reward's position, the hole at the origin
MEMBERS = 5  # members of each ensemble
LAYERS = 3  # hidden layers of each member
HORIZON = 3
ITERATIONS = 5
ACTION_BOUND = 1.0


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--hidden", type=int, default=200, help="width of the hidden layers")
    p.add_argument("--particles", type=int, default=1, help="particles per action sequence")
    p.add_argument("--steps", type=int, default=20, help="timed act() calls (after one warm-up)")
    p.add_argument("--models", type=int, default=1,
                   help="ensembles evaluated per step: K + 1 for K sources")
    p.add_argument("--threads", type=int, default=1, help="PyTorch intra-op threads")
    p.add_argument("--optimizer", choices=["cem", "icem", "mppi"], default="cem")
    p.add_argument("--population", type=int, default=300, help="action sequences per iteration")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="an optimiser parameter under transam's name (repeatable)")
    p.add_argument("--propagation", choices=["ts1", "tsinf"], default="ts1",
                   help="TS1: a random member every step; TS-inf: one member per particle")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true",
                   help="print a JSON object (median_ms, mean_ms, ...) as the last line")
    args = p.parse_args(argv)
    for name in ("hidden", "particles", "steps", "models", "threads", "population"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be at least 1")
    args.overrides = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep:
            p.error(f"--set {item!r} is not KEY=VALUE")
        try:
            args.overrides[key.strip()] = float(value)
        except ValueError:
            p.error(f"--set {item!r}: {value!r} is not a number")
    return args


class AggregatedEnsembles(models.Ensemble):
    """K + 1 ensembles whose predictions are combined per state dimension.

    Stands in for the TRANS-AM target model: every step evaluates all of them on the
    same inputs, then takes Σ_k θ[k] ⊙ g_k(s, a). The propagation of the members (TS1 or
    TS-inf) is that of the ensembles; with TS-inf all ensembles share the indices drawn
    at the start of a rollout.

    mbrl-lib's ensembles want a batch that is a multiple of their member count (iCEM's
    last iteration adds the mean to its population, which breaks that). Batches are
    padded with copies of their last row here and the padding dropped afterwards, so the
    optimisers run unmodified.
    """

    def __init__(self, ensembles, weights: torch.Tensor, propagation: str):
        super().__init__(MEMBERS, "cpu", propagation, deterministic=True)
        self.ensembles = torch.nn.ModuleList(ensembles)
        self.register_buffer("weights", weights)  # (K+1) × 1 × D, broadcast over the batch
        self.in_size = ensembles[0].in_size
        self.out_size = ensembles[0].out_size

    def _padded(self, n: int) -> int:
        return MEMBERS * math.ceil(n / MEMBERS)

    def forward(self, x, rng=None, propagation_indices=None, **_kwargs):
        n = x.shape[0]
        pad = self._padded(n) - n
        if pad:
            x = torch.cat([x, x[-1:].expand(pad, -1)])
        predictions = [
            e.forward(x, rng=rng, propagation_indices=propagation_indices)[0]
            for e in self.ensembles
        ]
        if len(predictions) == 1:
            # No sources: the auxiliary ensemble alone, as plain PETS (its weight is 1).
            return predictions[0][:n], None
        combined = torch.stack(predictions).mul_(self.weights).sum(dim=0)
        return combined[:n], None

    def sample_propagation_indices(self, batch_size, rng):
        # One permutation over the padded batch, shared by every ensemble.
        return torch.randperm(self._padded(batch_size), device=self.device)

    def loss(self, *_args, **_kwargs):
        raise NotImplementedError("a timing stand-in: nothing here is trained")

    def eval_score(self, *_args, **_kwargs):
        raise NotImplementedError("a timing stand-in: nothing here is trained")


def ensemble(hidden: int, propagation: str) -> models.GaussianMLP:
    return models.GaussianMLP(
        in_size=STATE_DIM + ACTION_DIM,
        out_size=STATE_DIM,
        device="cpu",
        num_layers=LAYERS,
        ensemble_size=MEMBERS,
        hid_size=hidden,
        deterministic=True,
        propagation_method=propagation,
        activation_fn_cfg={"_target_": "torch.nn.ReLU"},
    )


def aggregation_weights(k: int) -> torch.Tensor:
    """The start of θ_agg: each source 1/K, the auxiliary row 1 (just the auxiliary at K = 0)."""
    rows = ([1.0 / k] * k if k else []) + [1.0]
    return torch.tensor(rows, dtype=torch.float32).view(k + 1, 1, 1).expand(k + 1, 1, STATE_DIM).clone()


def dynamics_model(args) -> models.Model:
    propagation = {"ts1": "random_model", "tsinf": "fixed_model"}[args.propagation]
    k = args.models - 1
    net = AggregatedEnsembles(
        [ensemble(args.hidden, propagation) for _ in range(args.models)],
        aggregation_weights(k),
        propagation,
    )
    # Deltas as targets, z-scored inputs (the normaliser starts at mean 0, std 1, which is
    # the same arithmetic as a fitted one), reward computed from the state, not learned.
    return models.OneDTransitionRewardModel(
        net, target_is_delta=True, normalize=True, learned_rewards=False
    )


class CellSpaces:
    """The observation and action spaces ModelEnv asks an environment for."""

    def __init__(self):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (STATE_DIM,), np.float32)
        self.action_space = gym.spaces.Box(-ACTION_BOUND, ACTION_BOUND, (ACTION_DIM,), np.float32)


def peg_reward(_action: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
    """−‖p_peg‖²: the hole is at the origin (the same reward as `transam bench planner`)."""
    return -next_obs[:, PEG].square().sum(dim=1, keepdim=True)


def never_done(_action: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
    return torch.zeros(next_obs.shape[0], 1, dtype=torch.bool)


# transam's `--optimizer` names for mbrl-lib's.
MBRL_NAMES = {"population": "population_size", "iterations": "num_iterations"}
COUNTS = {"population_size", "num_iterations"}


def optimizer_config(name: str, population: int, overrides: dict | None = None) -> dict:
    """mbrl-lib's optimiser settings; the bounds are filled in by TrajectoryOptimizer."""
    config = base_optimizer_config(name, population)
    for key, value in (overrides or {}).items():
        key = MBRL_NAMES.get(key, key)
        if key not in config or key in ("_target_", "device", "lower_bound", "upper_bound"):
            raise SystemExit(f"--set {key}: not a parameter of mbrl-lib's {name}")
        config[key] = int(value) if key in COUNTS else value
    return config


def base_optimizer_config(name: str, population: int) -> dict:
    common = {"num_iterations": ITERATIONS, "population_size": population, "device": "cpu",
              "lower_bound": None, "upper_bound": None}
    if name == "cem":
        # elite_ratio 1/3 of 300 rounds up to the paper's 100 elites.
        return {"_target_": "mbrl.planning.CEMOptimizer", **common, "elite_ratio": 1 / 3,
                "alpha": 0.1, "return_mean_elites": True, "clipped_normal": False}
    if name == "icem":  # pets_icem_cartpole.yaml
        return {"_target_": "mbrl.planning.ICEMOptimizer", **common, "elite_ratio": 0.1,
                "population_decay_factor": 1.3, "colored_noise_exponent": 2.0,
                "keep_elite_frac": 0.3, "alpha": 0.1, "return_mean_elites": True,
                "population_size_module": MEMBERS}
    # mppi: pets_mppi_halfcheetah.yaml
    return {"_target_": "mbrl.planning.MPPIOptimizer", **common,
            "gamma": 0.9, "sigma": 1.0, "beta": 0.9}


def planning_agent(args) -> planning.TrajectoryOptimizerAgent:
    """A TrajectoryOptimizerAgent whose objective is the model's mean return over particles."""
    model_env = models.ModelEnv(
        CellSpaces(), dynamics_model(args), never_done, peg_reward,
        generator=torch.Generator().manual_seed(args.seed),
    )
    agent = planning.TrajectoryOptimizerAgent(
        omegaconf.OmegaConf.create(optimizer_config(args.optimizer, args.population, args.overrides)),
        [-ACTION_BOUND] * ACTION_DIM,
        [ACTION_BOUND] * ACTION_DIM,
        planning_horizon=HORIZON,
        replan_freq=1,
    )
    particles = args.particles
    agent.set_trajectory_eval_fn(
        lambda obs, sequences: model_env.evaluate_action_sequences(
            sequences, initial_state=obs, num_particles=particles
        )
    )
    return agent


def time_act(agent, steps: int) -> list:
    """Seconds of each of `steps` act() calls from one state, after one untimed call.

    Every call re-plans (replan_freq 1) from the previous plan shifted by one step, as an
    episode would; the state is held fixed so that only the planner is measured.
    """
    state = np.zeros(STATE_DIM, dtype=np.float32)
    seconds = []
    with torch.no_grad():
        agent.act(state)
        for _ in range(steps):
            start = time.perf_counter()
            agent.act(state)
            seconds.append(time.perf_counter() - start)
    return seconds


def main(argv=None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    seconds = time_act(planning_agent(args), args.steps)
    median = statistics.median(seconds)
    label = (f"mbrl-lib {args.optimizer} act(): population={args.population} hidden={args.hidden} "
             f"particles={args.particles} ({args.propagation}) models={args.models} "
             f"threads={args.threads}")
    print(f"{label}: median {median * 1e3:.2f} ms over {args.steps} calls")
    if args.json:
        print(json.dumps({
            "median_ms": median * 1e3,
            "mean_ms": statistics.fmean(seconds) * 1e3,
            "min_ms": min(seconds) * 1e3,
            "steps": args.steps,
            "optimizer": args.optimizer, "population": args.population,
            "overrides": args.overrides,
            "hidden": args.hidden, "particles": args.particles,
            "propagation": args.propagation, "models": args.models, "threads": args.threads,
            "torch": torch.__version__,
        }))
    else:
        print(median)


if __name__ == "__main__":
    main()
