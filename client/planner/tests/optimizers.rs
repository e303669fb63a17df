//! iCEM and MPPI beside CEM: the invariants every optimiser keeps (determinism, the
//! termination-aware objective, bounds), what is particular to each (iCEM's decaying
//! population and carried elites, MPPI's weighting), and their configuration checks.
#![allow(clippy::unwrap_used, clippy::type_complexity)]

use transam_models::dynamics::FnDynamics;
use transam_planner::{
    CemConfig, CemPlanner, IcemConfig, MppiConfig, Optimizer, PlannerError, Terminating,
};
use transam_testkit::dynamics::{Calls, MemberFn};

mod toy;
use toy::{DT, goal_reward, integrator, plan_enters_wall, wall_ends};

/// The default configuration with each optimiser at its defaults, except MPPI's
/// temperature: at 0.9 it weighs these toy returns, which differ by hundredths, almost
/// alike, so it is set on their scale.
fn every_optimizer() -> [CemConfig; 3] {
    [
        Optimizer::Cem,
        Optimizer::Icem(IcemConfig::default()),
        Optimizer::Mppi(MppiConfig {
            gamma: 100.0,
            ..MppiConfig::default()
        }),
    ]
    .map(|optimizer| CemConfig {
        optimizer,
        ..CemConfig::default()
    })
}

fn planner(config: CemConfig) -> CemPlanner {
    CemPlanner::new(config, &[-1.0, -1.0], &[1.0, 1.0]).unwrap()
}

/// `steps` MPC steps on the integrator: the actions' bits and the final state.
fn drive(p: &mut CemPlanner, goal: [f32; 2], steps: usize) -> (Vec<u32>, [f32; 2]) {
    let mut model = integrator();
    let mut s = [0.0f32, 0.0];
    let mut bits = Vec::new();
    for _ in 0..steps {
        let a = p.act(&mut model, &s, goal_reward(goal)).unwrap().to_vec();
        s = [s[0] + DT * a[0], s[1] + DT * a[1]];
        bits.extend(a.iter().map(|x| x.to_bits()));
    }
    (bits, s)
}

#[test]
fn every_optimizer_drives_a_point_mass_to_the_goal() {
    let goal = [0.6, -0.45];
    for config in every_optimizer() {
        let name = config.optimizer.name();
        let (_, s) = drive(&mut planner(config), goal, 25);
        let dist = ((s[0] - goal[0]).powi(2) + (s[1] - goal[1]).powi(2)).sqrt();
        assert!(
            dist < 0.05,
            "{name}: final state {s:?} is {dist} from the goal"
        );
    }
}

#[test]
fn every_optimizer_is_deterministic_given_its_seed() {
    for config in every_optimizer() {
        let name = config.optimizer.name();
        let config = CemConfig { seed: 7, ..config };
        let (a1, _) = drive(&mut planner(config.clone()), [0.3, 0.2], 5);
        let (a2, _) = drive(&mut planner(config.clone()), [0.3, 0.2], 5);
        assert_eq!(a1, a2, "{name}");
        let (a3, _) = drive(&mut planner(CemConfig { seed: 8, ..config }), [0.3, 0.2], 5);
        assert_ne!(a1, a3, "{name}: the seed changed nothing");
        // reset + reseed replays the same episode (iCEM forgets its carried elites).
        let mut p = planner(CemConfig { seed: 7, ..config });
        drive(&mut p, [0.3, 0.2], 3);
        p.reset();
        p.reseed(7);
        assert_eq!(drive(&mut p, [0.3, 0.2], 5).0, a1, "{name} after reset");
    }
}

/// Without the predicate the best plan runs straight at the goal, through the wall; with
/// it, no optimizer's plan (CEM's included) enters the wall.
#[test]
fn every_optimizer_avoids_what_the_termination_predicate_flags() {
    for config in every_optimizer() {
        let name = config.optimizer.name();
        let config = CemConfig { seed: 3, ..config };
        let mut blind = planner(config.clone());
        blind
            .act(&mut integrator(), &[0.0, 0.0], goal_reward([0.3, 0.0]))
            .unwrap();
        assert!(plan_enters_wall(&blind), "{name}: {:?}", blind.last_plan());
        let mut seeing = planner(config);
        let objective = Terminating {
            reward: goal_reward([0.3, 0.0]),
            ends: wall_ends(-100.0),
        };
        seeing
            .act(&mut integrator(), &[0.0, 0.0], objective)
            .unwrap();
        assert!(
            !plan_enters_wall(&seeing),
            "{name}: {:?}",
            seeing.last_plan()
        );
    }
}

#[test]
fn every_optimizer_stays_within_the_bounds() {
    let (lo, hi) = ([-0.5f32, 0.2], [0.25f32, 3.0]);
    let push = |_s: &[f32], a: &[f32], _n: &[f32], out: &mut [f32]| {
        for (o, a) in out.iter_mut().zip(a.chunks_exact(2)) {
            *o = 100.0 * (a[0] + a[1]);
        }
    };
    for config in every_optimizer() {
        let name = config.optimizer.name();
        let mut p = CemPlanner::new(config, &lo, &hi).unwrap();
        let within = |x: &[f32]| (0..2).all(|j| lo[j] <= x[j] && x[j] <= hi[j]);
        let mut model = FnDynamics::new(2, 2, |s: &[f32], a: &[f32], out: &mut [f32]| {
            assert!(a.chunks_exact(2).all(within), "an action out of bounds");
            out.copy_from_slice(s);
        });
        for _ in 0..5 {
            let a = p.act(&mut model, &[0.0, 0.0], push).unwrap().to_vec();
            assert!(within(&a), "{name}: {a:?}");
        }
        assert!(p.last_plan().chunks_exact(2).all(within), "{name}");
    }
}

#[test]
fn icem_population_decays_and_carries_its_elites() {
    let icem = IcemConfig {
        population: 100,
        population_decay_factor: 2.0,
        iterations: 3,
        ..IcemConfig::default()
    };
    // 10 elites, 3 kept: the first act has nothing to carry into its first iteration
    // (100, then 50 + 3 kept, 25 + the mean); the next carries 3 shifted elites into it.
    assert_eq!((icem.num_elites(), icem.keep_elite_size()), (10, 3));
    let config = CemConfig {
        optimizer: Optimizer::Icem(icem),
        ..CemConfig::default()
    };
    let calls = Calls::default();
    let mut model = MemberFn::new(2, 2, 1, |_, s: &[f32], a: &[f32], out: &mut [f32]| {
        out[0] = s[0] + DT * a[0];
        out[1] = s[1] + DT * a[1];
    })
    .recording(&calls);
    let mut p = planner(config.clone());
    p.act(&mut model, &[0.0, 0.0], goal_reward([1.0, 1.0]))
        .unwrap();
    let rows: Vec<usize> = calls.get().iter().map(|c| c.rows).collect();
    assert_eq!(rows, [[100; 3], [53; 3], [26; 3]].concat());
    p.act(&mut model, &[0.0, 0.0], goal_reward([1.0, 1.0]))
        .unwrap();
    let rows: Vec<usize> = calls.get()[9..].iter().map(|c| c.rows).collect();
    assert_eq!(rows, [[103; 3], [53; 3], [26; 3]].concat());
    assert_eq!(config.sequences_per_act(), 103 + 53 + 26);
    // A new episode carries nothing.
    p.reset();
    p.act(&mut model, &[0.0, 0.0], goal_reward([1.0, 1.0]))
        .unwrap();
    assert_eq!(calls.get()[18].rows, 100);
}

#[test]
fn mppi_weighs_by_temperature() {
    // The reward is the first step's first action: a hot (small gamma) MPPI averages
    // nearly uniformly and stays near the middle, a cold one follows the best samples.
    let reward = |_s: &[f32], a: &[f32], _n: &[f32], out: &mut [f32]| {
        for (o, a) in out.iter_mut().zip(a.chunks_exact(2)) {
            *o = a[0];
        }
    };
    let first_action = |gamma: f32| {
        let config = CemConfig {
            optimizer: Optimizer::Mppi(MppiConfig {
                gamma,
                iterations: 1,
                beta: 1.0,
                ..MppiConfig::default()
            }),
            ..CemConfig::default()
        };
        planner(config)
            .act(&mut integrator(), &[0.0, 0.0], reward)
            .unwrap()[0]
    };
    let hot = first_action(0.01);
    let cold = first_action(50.0);
    assert!(hot.abs() < 0.1, "hot MPPI moved to {hot}");
    assert!(cold > 0.6, "cold MPPI stayed at {cold}");
}

/// The `--optimizer` error of `config`: the field it names and its reason.
fn refusal(optimizer: Optimizer) -> (String, String) {
    let config = CemConfig {
        optimizer,
        ..CemConfig::default()
    };
    match config.validate() {
        Err(PlannerError::InvalidConfig { field, reason }) => (field, reason),
        other => panic!("{optimizer:?} was not refused: {other:?}"),
    }
}

#[test]
fn bad_parameters_are_refused_naming_the_parameter() {
    let icem = |set: fn(&mut IcemConfig)| {
        let mut c = IcemConfig::default();
        set(&mut c);
        Optimizer::Icem(c)
    };
    let mppi = |set: fn(&mut MppiConfig)| {
        let mut c = MppiConfig::default();
        set(&mut c);
        Optimizer::Mppi(c)
    };
    for (optimizer, param, says) in [
        // 300 / 1.3^4 ≈ 105 ≥ 30 elites, but 75 / 2^5 ≈ 3 < 8.
        (
            icem(|c| {
                c.population = 75;
                c.population_decay_factor = 2.0;
                c.iterations = 6;
            }),
            "population_decay_factor",
            "below its 8 elites",
        ),
        (
            icem(|c| c.colored_noise_exponent = 5.5),
            "colored_noise_exponent",
            "[0, 5]",
        ),
        (
            icem(|c| c.colored_noise_exponent = -0.1),
            "colored_noise_exponent",
            "[0, 5]",
        ),
        (icem(|c| c.alpha = f32::NAN), "alpha", "not a finite"),
        (
            icem(|c| c.elite_ratio = f32::INFINITY),
            "elite_ratio",
            "not a finite",
        ),
        (
            icem(|c| c.keep_elite_frac = 1.5),
            "keep_elite_frac",
            "[0, 1]",
        ),
        (icem(|c| c.population = 0), "population", "at least 1"),
        (
            mppi(|c| c.gamma = 0.0),
            "gamma",
            "temperature must be above 0",
        ),
        (mppi(|c| c.gamma = -1.0), "gamma", "above 0"),
        (mppi(|c| c.sigma = f32::NAN), "sigma", "not a finite"),
        (mppi(|c| c.beta = 0.0), "beta", "(0, 1]"),
    ] {
        let (field, reason) = refusal(optimizer);
        assert_eq!(field, "optimizer");
        assert!(reason.contains(param) && reason.contains(says), "{reason}");
    }
    // The defaults, and a decay that stays just at the elites, are fine.
    for config in every_optimizer() {
        config.validate().unwrap();
    }
    let edge = IcemConfig {
        population: 80,
        population_decay_factor: 2.0,
        iterations: 4,
        ..IcemConfig::default()
    };
    assert_eq!((edge.decayed_population(3), edge.num_elites()), (10, 8));
    CemConfig {
        optimizer: Optimizer::Icem(edge),
        ..CemConfig::default()
    }
    .validate()
    .unwrap();
}

#[test]
fn cem_serialises_without_the_optimizer_and_others_name_theirs() {
    let cem = serde_json::to_value(CemConfig::default()).unwrap();
    assert!(cem.get("optimizer").is_none(), "{cem}");
    let back: CemConfig = serde_json::from_value(cem).unwrap();
    assert_eq!(back, CemConfig::default());
    let icem = CemConfig {
        optimizer: Optimizer::Icem(IcemConfig::default()),
        ..CemConfig::default()
    };
    let json = serde_json::to_value(&icem).unwrap();
    assert_eq!(json["optimizer"]["icem"]["population_decay_factor"], 1.3f32);
    assert_eq!(serde_json::from_value::<CemConfig>(json).unwrap(), icem);
    let mppi: CemConfig =
        serde_json::from_str(r#"{"optimizer": {"mppi": {"population_size": 50}}}"#).unwrap();
    assert_eq!(
        mppi.optimizer,
        Optimizer::Mppi(MppiConfig {
            population: 50,
            ..MppiConfig::default()
        })
    );
}
