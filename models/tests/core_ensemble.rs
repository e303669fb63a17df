//! Behaviour of the bootstrap MLP ensemble: fitting, member routing, parameters, bad input.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use transam_models::data::Transitions;
use transam_models::dynamics::Batch;
use transam_models::ensemble::{Ensemble, EnsembleConfig, Propagation, assign_members};
use transam_models::{Dynamics, ModelError};
use transam_testkit::ensemble::small_config;

/// A smooth 2-D system: s' = s + [0.1 a0 + 0.05 sin(s1), -0.2 a0 + 0.1 s0].
fn truth(s: &[f32], a: &[f32]) -> [f32; 2] {
    [
        s[0] + 0.1 * a[0] + 0.05 * s[1].sin(),
        s[1] - 0.2 * a[0] + 0.1 * s[0],
    ]
}

fn dataset(rows: usize, seed: u64) -> Transitions {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut t = Transitions::new(2, 1);
    for _ in 0..rows {
        let s = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
        let a = [rng.random_range(-1.0..1.0)];
        t.push(&s, &a, &truth(&s, &a)).unwrap();
    }
    t
}

/// A small 2-state, 1-action ensemble (model seed `seed`) trained `epochs` epochs on `data`
/// with shuffle seed `shuffle`.
fn trained(data: &Transitions, seed: u64, epochs: usize, shuffle: u64) -> Ensemble {
    let mut model = Ensemble::new(2, 1, &small_config(), seed).unwrap();
    model
        .train(data, epochs, &mut ChaCha8Rng::seed_from_u64(shuffle))
        .unwrap();
    model
}

#[test]
fn training_learns_the_dynamics_and_is_deterministic() {
    let data = dataset(400, 1);
    let mut model = Ensemble::new(2, 1, &small_config(), 7).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let report = model.train(&data, 40, &mut rng).unwrap();
    assert_eq!(report.epoch_losses.len(), 40);
    assert!(
        report.final_loss < report.epoch_losses[0] / 5.0,
        "{:?}",
        report.epoch_losses
    );

    let test = dataset(100, 2);
    let mut next = vec![0.0; 200];
    model
        .predict(Batch::mean(&test.states, &test.actions), &mut next)
        .unwrap();
    let mut err = 0.0f32;
    let mut scale = 0.0f32;
    for i in 0..100 {
        for j in 0..2 {
            let delta = test.next_states[i * 2 + j] - test.states[i * 2 + j];
            err += (next[i * 2 + j] - test.next_states[i * 2 + j]).powi(2);
            scale += delta * delta;
        }
    }
    // Relative error of the predicted deltas well below that of "do nothing".
    assert!(err < 0.05 * scale, "err {err} vs delta energy {scale}");

    let mut again = Ensemble::new(2, 1, &small_config(), 7).unwrap();
    again
        .train(&data, 40, &mut ChaCha8Rng::seed_from_u64(3))
        .unwrap();
    assert_eq!(again.to_params(), model.to_params());
}

#[test]
fn member_routing_matches_single_member_predictions_and_mean() {
    let data = dataset(200, 4);
    let mut model = trained(&data, 8, 3, 5);
    let n = 50;
    let (s, a) = (&data.states[..n * 2], &data.actions[..n]);
    let mut per_member = vec![vec![0.0; n * 2]; 3];
    for (m, out) in per_member.iter_mut().enumerate() {
        model
            .predict(Batch::new(s, a, &vec![m as u32; n]), out)
            .unwrap();
    }
    assert_ne!(per_member[0], per_member[1], "members must differ");
    let members: Vec<u32> = (0..n).map(|i| ((i * 7) % 3) as u32).collect();
    let mut mixed = vec![0.0; n * 2];
    model
        .predict(Batch::new(s, a, &members), &mut mixed)
        .unwrap();
    for i in 0..n {
        let m = members[i] as usize;
        for j in 0..2 {
            assert!((mixed[i * 2 + j] - per_member[m][i * 2 + j]).abs() < 1e-5);
        }
    }
    let mut mean = vec![0.0; n * 2];
    model.predict(Batch::mean(s, a), &mut mean).unwrap();
    for k in 0..n * 2 {
        let want = (per_member[0][k] + per_member[1][k] + per_member[2][k]) / 3.0;
        assert!((mean[k] - want).abs() < 1e-5);
    }
    // A batch of one row predicts the same as inside a larger batch (eval mode).
    let mut one = [0.0; 2];
    model
        .predict(Batch::new(&s[..2], &a[..1], &[2]), &mut one)
        .unwrap();
    assert!((one[0] - per_member[2][0]).abs() < 1e-5 && (one[1] - per_member[2][1]).abs() < 1e-5);
}

#[test]
fn params_round_trip_predicts_identically() {
    let data = dataset(100, 6);
    let mut model = trained(&data, 9, 2, 1);
    let params = model.to_params();
    assert_eq!(params.members.len(), 3);
    assert_eq!(params.hidden_sizes(), vec![32, 32]);
    let mut back = Ensemble::from_params(params.clone()).unwrap();
    assert_eq!(back.to_params(), params);
    let (mut x, mut y) = (vec![0.0; 20], vec![0.0; 20]);
    let members = [0, 1, 2, 0, 1, 2, 0, 1, 2, 0];
    model
        .predict(
            Batch::new(&data.states[..20], &data.actions[..10], &members),
            &mut x,
        )
        .unwrap();
    back.predict(
        Batch::new(&data.states[..20], &data.actions[..10], &members),
        &mut y,
    )
    .unwrap();
    assert_eq!(x, y);

    let mut bad = params;
    bad.target_norm.std[1] = f32::INFINITY;
    assert!(matches!(
        Ensemble::from_params(bad),
        Err(ModelError::NonFinite { .. })
    ));
}

#[test]
fn bad_input_is_an_error_naming_the_sizes() {
    let mut model = Ensemble::new(2, 1, &small_config(), 1).unwrap();
    let mut next = [0.0; 2];
    let e = model
        .predict(Batch::mean(&[0.0, 0.0], &[0.0, 1.0]), &mut next)
        .unwrap_err();
    assert!(e.to_string().contains("actions length is 2"), "{e}");
    let e = model
        .predict(Batch::new(&[0.0, 0.0], &[0.0], &[3]), &mut next)
        .unwrap_err();
    assert!(e.to_string().contains("members[0]"), "{e}");
    let e = model
        .predict(Batch::mean(&[f32::NAN, 0.0], &[0.0]), &mut next)
        .unwrap_err();
    assert!(e.to_string().contains("states"), "{e}");

    let wrong = Transitions::new(3, 1);
    let e = model
        .train(&wrong, 1, &mut ChaCha8Rng::seed_from_u64(0))
        .unwrap_err();
    assert!(
        e.to_string().contains("state dim is 3") && e.to_string().contains("needs 2"),
        "{e}"
    );
    let mut one = Transitions::new(2, 1);
    one.push(&[0.0, 0.0], &[0.0], &[0.0, 0.0]).unwrap();
    assert!(
        model
            .train(&one, 1, &mut ChaCha8Rng::seed_from_u64(0))
            .is_err()
    );

    let bad = EnsembleConfig {
        batch_size: 1,
        ..small_config()
    };
    let e = Ensemble::new(2, 1, &bad, 0).unwrap_err();
    assert!(e.to_string().contains("batch_size"), "{e}");
}

#[test]
fn divergence_rolls_back_to_the_last_finite_model() {
    let data = dataset(200, 10);
    let mut model = trained(&data, 2, 1, 1);
    let before = model.to_params();
    // An absurd learning rate blows the parameters up within an epoch.
    model.set_lr(1e30).unwrap();
    let e = model
        .train_epoch(&data, &mut ChaCha8Rng::seed_from_u64(2))
        .unwrap_err();
    assert!(matches!(e, ModelError::NonFinite { .. }), "{e}");
    let after = model.to_params();
    // Normalisers were fitted on the same data, so the whole parameter set is unchanged.
    assert_eq!(after, before);
    after.validate().unwrap();
}

#[test]
fn assign_members_draws_per_step_or_per_plan() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut members = vec![0u32; 64];
    assign_members(Propagation::TsInf, 0, 5, &mut rng, &mut members);
    assert!(members.iter().all(|&m| m < 5));
    let first = members.clone();
    assign_members(Propagation::TsInf, 1, 5, &mut rng, &mut members);
    assert_eq!(members, first);
    assign_members(Propagation::Ts1, 1, 5, &mut rng, &mut members);
    assert_ne!(members, first);
    let mut seen = [false; 5];
    members.iter().for_each(|&m| seen[m as usize] = true);
    assert!(seen.iter().all(|&s| s));
}

#[test]
fn members_rows_split_across_threads_give_the_bits_of_one_thread() {
    let data = dataset(400, 9);
    let model = trained(&data, 11, 3, 12);
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    // Up to 400 rows per member: one block, two, three or four.
    for n in [4, 30, 61, 300, 1201] {
        let s: Vec<f32> = (0..n * 2).map(|_| rng.random_range(-1.0..1.0)).collect();
        let a: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let members: Vec<u32> = (0..n).map(|i| ((i * 7) % 3) as u32).collect();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let mut m = model.clone();
            let mut out = vec![0.0f32; n * 2];
            pool.install(|| m.predict(Batch::new(&s, &a, &members), &mut out))
                .unwrap();
            out.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        };
        let one = run(1);
        for threads in [2, 3, 4] {
            assert_eq!(run(threads), one, "{n} rows on {threads} threads");
        }
    }
}
