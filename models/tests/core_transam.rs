//! The TRANS-AM aggregate: each documented decision, proved on sources whose mixture is known.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use transam_models::data::Transitions;
use transam_models::dynamics::{Batch, FnDynamics};
use transam_models::ensemble::Ensemble;
use transam_models::transam::{AggregationMode, TransAm, TransAmConfig, TransAmState};
use transam_models::{Dynamics, ModelError};
use transam_testkit::dynamics::{Calls, MemberFn};
use transam_testkit::ensemble::small_config;

/// The two source motions (deltas) of a 2-D system with a 1-D action.
fn f1(s: &[f32], a: &[f32]) -> [f32; 2] {
    [0.2 * a[0] + 0.1 * s[1], -0.1 * s[0]]
}
fn f2(s: &[f32], a: &[f32]) -> [f32; 2] {
    [0.05 * s[0].sin(), 0.3 * a[0] - 0.05 * s[1]]
}
/// True per-dimension mixture: dimension 0 = 0.3 f1 + 0.7 f2, dimension 1 = 0.8 f1 + 0.2 f2.
const MIX: [[f32; 2]; 2] = [[0.3, 0.8], [0.7, 0.2]];

fn source(f: fn(&[f32], &[f32]) -> [f32; 2]) -> Box<dyn Dynamics + Send> {
    Box::new(FnDynamics::new(
        2,
        1,
        move |s: &[f32], a: &[f32], out: &mut [f32]| {
            let d = f(s, a);
            out[0] = s[0] + d[0];
            out[1] = s[1] + d[1];
        },
    ))
}

fn sources() -> Vec<Box<dyn Dynamics + Send>> {
    vec![source(f1), source(f2)]
}

/// Target transitions: the known mixture plus `residual(s)` that no source explains.
fn dataset(rows: usize, seed: u64, residual: f32) -> Transitions {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut t = Transitions::new(2, 1);
    for _ in 0..rows {
        let s = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
        let a = [rng.random_range(-1.0..1.0)];
        let (d1, d2) = (f1(&s, &a), f2(&s, &a));
        let mut next = [0.0; 2];
        for j in 0..2 {
            next[j] = s[j] + MIX[0][j] * d1[j] + MIX[1][j] * d2[j];
        }
        next[0] += residual * (2.0 * s[0] * s[1]).cos();
        next[1] += residual * s[0] * a[0];
        t.push(&s, &a, &next).unwrap();
    }
    t
}

fn config(mode: AggregationMode) -> TransAmConfig {
    TransAmConfig {
        mode,
        aux: small_config(),
        agg_lr: Some(1e-2),
        ..TransAmConfig::default()
    }
}

#[test]
fn default_aux_row_starts_at_one() {
    assert_eq!(TransAmConfig::default().aux_init, 1.0);
    let m = TransAm::new(sources(), 2, 1, &config(AggregationMode::Full), 1).unwrap();
    assert_eq!(m.weight_matrix().2, &[0.5, 0.5, 0.5, 0.5, 1.0, 1.0]);
}

#[test]
fn initial_model_is_the_source_mean_in_delta_space() {
    let cfg = TransAmConfig {
        aux_init: 0.0,
        ..config(AggregationMode::Full)
    };
    let mut m = TransAm::new(sources(), 2, 1, &cfg, 1).unwrap();
    let (rows, cols, w) = m.weight_matrix();
    assert_eq!((rows, cols), (3, 2));
    assert_eq!(w, &[0.5, 0.5, 0.5, 0.5, 0.0, 0.0]);
    let s = [0.4, -0.2, 0.1, 0.9];
    let a = [0.5, -1.0];
    let mut next = [0.0; 4];
    m.predict(Batch::mean(&s, &a), &mut next).unwrap();
    for r in 0..2 {
        let (st, ac) = (&s[r * 2..r * 2 + 2], &a[r..r + 1]);
        let (d1, d2) = (f1(st, ac), f2(st, ac));
        for j in 0..2 {
            let want = st[j] + 0.5 * d1[j] + 0.5 * d2[j];
            assert!((next[r * 2 + j] - want).abs() < 1e-6);
        }
    }
}

#[test]
fn no_aux_training_recovers_the_per_dimension_mixture() {
    let data = dataset(1000, 2, 0.0);
    let mut m = TransAm::new(sources(), 2, 1, &config(AggregationMode::NoAux), 3).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let report = m.train(&data, 60, &mut rng).unwrap();
    assert!(report.final_loss < 1e-4, "{:?}", report.epoch_losses);
    let w = m.weights();
    for k in 0..2 {
        for j in 0..2 {
            assert!(
                (w[k * 2 + j] - MIX[k][j]).abs() < 0.02,
                "θ[{k}][{j}] = {} (want {})",
                w[k * 2 + j],
                MIX[k][j]
            );
        }
    }
    // The aux row is never evaluated nor trained.
    assert_eq!(&w[4..], &[0.0, 0.0]);
}

#[test]
fn full_mode_moves_weights_toward_the_mixture_and_learns_the_residual() {
    let data = dataset(1000, 5, 0.05);
    let test = dataset(200, 6, 0.05);
    let mut full = TransAm::new(sources(), 2, 1, &config(AggregationMode::Full), 7).unwrap();
    let mut no_aux = TransAm::new(sources(), 2, 1, &config(AggregationMode::NoAux), 7).unwrap();
    full.train(&data, 40, &mut ChaCha8Rng::seed_from_u64(8))
        .unwrap();
    no_aux
        .train(&data, 40, &mut ChaCha8Rng::seed_from_u64(8))
        .unwrap();
    let w = full.weights();
    // Dimension 1's source weights are well separated in the truth (0.8 vs 0.2).
    assert!(w[1] > w[3] + 0.2, "{w:?}");
    assert!(
        w[4] != 0.0 && w[5] != 0.0,
        "aux row must leave its initial 0: {w:?}"
    );
    let mse = |m: &mut TransAm| {
        let mut next = vec![0.0; 400];
        m.predict(Batch::mean(&test.states, &test.actions), &mut next)
            .unwrap();
        next.iter()
            .zip(&test.next_states)
            .map(|(p, t)| (p - t).powi(2))
            .sum::<f32>()
            / 400.0
    };
    let (e_full, e_no_aux) = (mse(&mut full), mse(&mut no_aux));
    // The residual (amplitude 0.05, mean square ≈ 1e-3) is only learnable with the aux.
    assert!(
        e_full < 0.5 * e_no_aux,
        "full {e_full} vs no-aux {e_no_aux}"
    );
}

#[test]
fn mean_agg_weights_never_move_but_aux_learns() {
    let data = dataset(500, 9, 0.05);
    let mut m = TransAm::new(sources(), 2, 1, &config(AggregationMode::MeanAgg), 10).unwrap();
    assert_eq!(m.weights(), &[0.5, 0.5, 0.5, 0.5, 1.0, 1.0]);
    let report = m
        .train(&data, 20, &mut ChaCha8Rng::seed_from_u64(11))
        .unwrap();
    assert_eq!(m.weights(), &[0.5, 0.5, 0.5, 0.5, 1.0, 1.0]);
    assert!(
        report.final_loss < 0.5 * report.epoch_losses[0],
        "{:?}",
        report.epoch_losses
    );
}

#[test]
fn scratch_is_exactly_a_plain_ensemble() {
    let data = dataset(300, 12, 0.05);
    let mut scratch =
        TransAm::new(Vec::new(), 2, 1, &config(AggregationMode::Scratch), 13).unwrap();
    let mut plain = Ensemble::new(2, 1, &small_config(), 13).unwrap();
    let r1 = scratch
        .train(&data, 5, &mut ChaCha8Rng::seed_from_u64(14))
        .unwrap();
    let r2 = plain
        .train(&data, 5, &mut ChaCha8Rng::seed_from_u64(14))
        .unwrap();
    assert_eq!(r1, r2);
    assert_eq!(scratch.aux().to_params(), plain.to_params());
    assert_eq!(scratch.weights(), &[1.0, 1.0]);
    let members = [0u32, 1, 2, 1];
    let (mut a, mut b) = (vec![0.0; 8], vec![0.0; 8]);
    scratch
        .predict(
            Batch::new(&data.states[..8], &data.actions[..4], &members),
            &mut a,
        )
        .unwrap();
    plain
        .predict(
            Batch::new(&data.states[..8], &data.actions[..4], &members),
            &mut b,
        )
        .unwrap();
    assert_eq!(a, b);
}

/// A source that records which members it was asked for and predicts `s + member`.
fn recorder(seen: &Calls) -> Box<dyn Dynamics + Send> {
    let model = MemberFn::new(2, 1, 2, |member, s: &[f32], _a: &[f32], out: &mut [f32]| {
        let m = member.unwrap_or(0) as f32;
        out[0] = s[0] + m;
        out[1] = s[1] + m;
    });
    Box::new(model.recording(seen))
}

#[test]
fn row_member_m_uses_member_m_mod_ek_of_each_source() {
    let seen = Calls::default();
    let srcs: Vec<Box<dyn Dynamics + Send>> = vec![recorder(&seen), source(f1)];
    let mut m = TransAm::new(srcs, 2, 1, &config(AggregationMode::Full), 1).unwrap();
    assert_eq!(m.ensemble_size(), 3);
    let mut next = vec![0.0; 8];
    m.predict(Batch::new(&[0.0; 8], &[0.0; 4], &[0, 1, 2, 1]), &mut next)
        .unwrap();
    assert_eq!(seen.members(), vec![0, 1, 0, 1]);
    let e = m
        .predict(Batch::new(&[0.0; 8], &[0.0; 4], &[0, 1, 3, 1]), &mut next)
        .unwrap_err();
    assert!(e.to_string().contains("members[2]"), "{e}");
}

#[test]
fn dimension_mismatches_and_mode_misuse_are_named() {
    let wrong: Box<dyn Dynamics + Send> = Box::new(FnDynamics::new(
        3,
        1,
        |_: &[f32], _: &[f32], _: &mut [f32]| {},
    ));
    let e = TransAm::new(
        vec![source(f1), wrong],
        2,
        1,
        &config(AggregationMode::Full),
        0,
    )
    .unwrap_err();
    assert_eq!(
        e.to_string(),
        "dimension mismatch: source 1 state dim is 3 but the target's state dim needs 2"
    );
    let e = TransAm::new(sources(), 2, 1, &config(AggregationMode::Scratch), 0).unwrap_err();
    assert!(
        e.to_string().contains("scratch mode takes no source"),
        "{e}"
    );
    let e = TransAm::new(Vec::new(), 2, 1, &config(AggregationMode::MeanAgg), 0).unwrap_err();
    assert!(e.to_string().contains("at least one source"), "{e}");

    let mut m = TransAm::new(sources(), 2, 1, &config(AggregationMode::Full), 0).unwrap();
    let wrong_data = Transitions::new(2, 2);
    let e = m
        .train(&wrong_data, 1, &mut ChaCha8Rng::seed_from_u64(0))
        .unwrap_err();
    assert!(e.to_string().contains("action dim is 2"), "{e}");
}

#[test]
fn a_non_finite_source_is_an_error_naming_it() {
    let nan: Box<dyn Dynamics + Send> = Box::new(FnDynamics::new(
        2,
        1,
        |_: &[f32], _: &[f32], out: &mut [f32]| out.fill(f32::NAN),
    ));
    let mut m = TransAm::new(
        vec![source(f1), nan],
        2,
        1,
        &config(AggregationMode::Full),
        0,
    )
    .unwrap();
    let mut next = [0.0; 2];
    let e = m
        .predict(Batch::mean(&[0.0, 0.0], &[0.0]), &mut next)
        .unwrap_err();
    assert!(e.to_string().contains("source 1"), "{e}");
    let data = dataset(50, 1, 0.0);
    let before = m.weights().to_vec();
    let e = m
        .train(&data, 1, &mut ChaCha8Rng::seed_from_u64(0))
        .unwrap_err();
    assert!(e.to_string().contains("source 1"), "{e}");
    assert_eq!(m.weights(), &before[..]);
}

#[test]
fn divergence_leaves_weights_and_aux_at_the_last_finite_state() {
    let data = dataset(200, 3, 0.05);
    let mut cfg = config(AggregationMode::Full);
    cfg.aux.lr = 1e30;
    cfg.agg_lr = Some(1e30);
    let mut m = TransAm::new(sources(), 2, 1, &cfg, 2).unwrap();
    let before = m.snapshot();
    let e = m
        .train(&data, 3, &mut ChaCha8Rng::seed_from_u64(1))
        .unwrap_err();
    assert!(matches!(e, ModelError::NonFinite { .. }), "{e}");
    let after = m.snapshot();
    assert_eq!(after.weights, before.weights);
    after.aux.validate().unwrap();
    assert!(after.weights.iter().all(|w| w.is_finite()));
}

#[test]
fn snapshot_restores_exactly_through_json() {
    let data = dataset(300, 15, 0.05);
    let mut m = TransAm::new(sources(), 2, 1, &config(AggregationMode::Full), 16).unwrap();
    m.train(&data, 3, &mut ChaCha8Rng::seed_from_u64(17))
        .unwrap();
    let json = serde_json::to_string(&m.snapshot()).unwrap();
    let state: TransAmState = serde_json::from_str(&json).unwrap();
    let mut back = TransAm::new(sources(), 2, 1, &config(AggregationMode::Full), 99).unwrap();
    back.restore(&state).unwrap();
    assert_eq!(back.weights(), m.weights());
    // Resumed training continues identically (optimiser moments included).
    m.train(&data, 2, &mut ChaCha8Rng::seed_from_u64(18))
        .unwrap();
    back.train(&data, 2, &mut ChaCha8Rng::seed_from_u64(18))
        .unwrap();
    assert_eq!(back.snapshot(), m.snapshot());

    let mut other = TransAm::new(sources(), 2, 1, &config(AggregationMode::NoAux), 0).unwrap();
    assert!(
        other
            .restore(&state)
            .unwrap_err()
            .to_string()
            .contains("mode")
    );
}

/// Measures whether starting the aux row at 0 slows learning versus 1/(K+1) and 1 (the
/// default) on a target with a residual no source explains, on a fixed data set (numbers
/// quoted in docs/method.md; run with
/// `cargo test -p transam-models --release --test core_transam aux_init -- --nocapture`).
#[test]
fn aux_init_zero_does_not_trap_learning() {
    let data = dataset(1000, 20, 0.1);
    let test = dataset(300, 21, 0.1);
    let mut results = Vec::new();
    for aux_init in [0.0f32, 1.0 / 3.0, 1.0] {
        let cfg = TransAmConfig {
            aux_init,
            ..config(AggregationMode::Full)
        };
        let mut m = TransAm::new(sources(), 2, 1, &cfg, 22).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let mut curve = Vec::new();
        // Test MSE before training, then after 1, 2, 4, 8, 16 epochs in total.
        for epochs in [0, 1, 1, 2, 4, 8] {
            m.train(&data, epochs, &mut rng).unwrap();
            let mut next = vec![0.0; 600];
            m.predict(Batch::mean(&test.states, &test.actions), &mut next)
                .unwrap();
            let mse = next
                .iter()
                .zip(&test.next_states)
                .map(|(p, t)| (p - t).powi(2))
                .sum::<f32>()
                / 600.0;
            curve.push(mse);
        }
        println!(
            "aux_init {aux_init:.3}: test MSE after 0,1,2,4,8,16 epochs {curve:?}, weights {:?}",
            m.weights()
        );
        results.push(curve);
    }
    let (zero, third, one) = (&results[0], &results[1], &results[2]);
    // No trap on a fixed data set: from 0 the model ends within 50 % of the other starts.
    assert!(zero[5] < 1.5 * third[5], "0: {zero:?} vs 1/3: {third:?}");
    assert!(zero[5] < 1.5 * one[5], "0: {zero:?} vs 1: {one:?}");
    for curve in &results {
        assert!(
            curve[5] < 0.1 * curve[0],
            "learning must progress: {curve:?}"
        );
    }
}
