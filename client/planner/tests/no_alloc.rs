//! `act` allocates nothing after its first call, with every optimiser: all scratch lives
//! in the planner.
#![allow(clippy::unwrap_used, clippy::type_complexity)]

use transam_planner::{CemConfig, CemPlanner, IcemConfig, MppiConfig, Optimizer, Propagation};
use transam_testkit::dynamics::MemberFn;

/// A three-member linear ensemble that allocates nothing itself.
fn linear3() -> MemberFn<impl FnMut(Option<u32>, &[f32], &[f32], &mut [f32])> {
    MemberFn::new(4, 2, 3, |member, s: &[f32], a: &[f32], out: &mut [f32]| {
        let gain = 0.1 * (1.0 + member.unwrap_or(1) as f32);
        for j in 0..4 {
            out[j] = s[j] + gain * a[j % 2];
        }
    })
}

fn reward(_s: &[f32], _a: &[f32], next: &[f32], out: &mut [f32]) {
    for (o, n) in out.iter_mut().zip(next.chunks_exact(4)) {
        *o = -n.iter().map(|x| (x - 0.5) * (x - 0.5)).sum::<f32>();
    }
}

#[test]
fn act_allocates_nothing_after_the_first_call() {
    let optimizers = [
        Optimizer::Cem,
        Optimizer::Icem(IcemConfig::default()),
        Optimizer::Mppi(MppiConfig::default()),
    ];
    for (propagation, optimizer) in [Propagation::Ts1, Propagation::TsInf]
        .into_iter()
        .flat_map(|p| optimizers.map(|o| (p, o)))
    {
        let config = CemConfig {
            particles: 3,
            propagation,
            optimizer,
            ..CemConfig::default()
        };
        let mut p = CemPlanner::new(config, &[-1.0, -1.0], &[1.0, 1.0]).unwrap();
        let mut model = linear3();
        let state = [0.0f32; 4];
        p.act(&mut model, &state, reward).unwrap();
        let info = allocation_counter::measure(|| {
            for _ in 0..3 {
                let a = p.act(&mut model, &state, reward).unwrap();
                assert!(a.iter().all(|x| x.is_finite()));
            }
            p.reset();
            p.act(&mut model, &state, reward).unwrap();
        });
        assert_eq!(
            info.count_total,
            0,
            "{propagation:?} {}: {info:?}",
            optimizer.name()
        );
    }
}
