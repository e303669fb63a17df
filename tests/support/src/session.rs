//! The tiny MBRL session settings: small models and planner so a session takes seconds —
//! the loop, the files and the reports are under test, not the learning.
//!
//! Two sets, because the two suites that share them always ran different sessions and
//! nothing proves their results independent of the difference (timings of a killed or
//! cut-off run, the runs the e2e suites report and read back):
//!
//! - [`TINY`], the client's CLI tests (`client/tests`): 10 elites, 2 training epochs, the
//!   default horizon (3);
//! - [`TINY_E2E`], the end-to-end tests (`tests/tests`): 8 elites, 3 training epochs,
//!   horizon 2.
//!
//! Both have hidden width 16, 2 members, 40 CEM samples and 2 CEM iterations. [`TINY_CEM`]
//! is the planner part of [`TINY`], for a command that takes only planner flags
//! (`transam ur5 jitter`).

/// The model part of both sets: hidden width 16, 2 members.
const MODEL: [&str; 4] = ["--hidden", "16", "--members", "2"];

/// The planner part of [`TINY`]: 40 samples, 10 elites, 2 iterations.
pub const TINY_CEM: [&str; 6] = ["--samples", "40", "--elites", "10", "--iterations", "2"];

/// The client CLI tests' session: [`TINY_CEM`], hidden 16, 2 members, 2 training epochs.
pub const TINY: [&str; 12] = concat(concat::<4, 6, 10>(MODEL, TINY_CEM), ["--train-epochs", "2"]);

/// The end-to-end tests' session: hidden 16, 2 members, 40 samples, 8 elites, 2
/// iterations, 3 training epochs, horizon 2.
pub const TINY_E2E: [&str; 14] = concat(
    MODEL,
    [
        "--samples",
        "40",
        "--elites",
        "8",
        "--iterations",
        "2",
        "--train-epochs",
        "3",
        "--horizon",
        "2",
    ],
);

/// `a` then `b`; `N` must be their summed length (checked at compile time).
const fn concat<const A: usize, const B: usize, const N: usize>(
    a: [&'static str; A],
    b: [&'static str; B],
) -> [&'static str; N] {
    assert!(A + B == N, "the joined length is the sum of the parts");
    let mut out = [""; N];
    let mut i = 0;
    while i < A {
        out[i] = a[i];
        i += 1;
    }
    while i < N {
        out[i] = b[i - A];
        i += 1;
    }
    out
}

/// The session settings of `transam run` with `flags` (e.g. [`TINY_E2E`]) on top of the
/// defaults, for code that takes them as a value (`transam::cli::demo::run_with`).
#[cfg(feature = "cli")]
pub fn session_args(flags: &[&str]) -> transam::cli::common::SessionArgs {
    #[derive(clap::Parser)]
    struct Session {
        #[command(flatten)]
        session: transam::cli::common::SessionArgs,
    }
    let argv = std::iter::once("transam").chain(flags.iter().copied());
    <Session as clap::Parser>::try_parse_from(argv)
        .unwrap_or_else(|e| panic!("session flags {flags:?}: {e}"))
        .session
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sets_hold_what_their_documentation_says() {
        let joined = |flags: &[&str]| flags.join(" ");
        assert_eq!(
            joined(&TINY),
            "--hidden 16 --members 2 --samples 40 --elites 10 --iterations 2 --train-epochs 2"
        );
        assert_eq!(joined(&TINY[4..10]), joined(&TINY_CEM));
        assert_eq!(
            joined(&TINY_E2E),
            "--hidden 16 --members 2 --samples 40 --elites 8 --iterations 2 --train-epochs 3 \
             --horizon 2"
        );
    }

    #[cfg(feature = "cli")]
    #[test]
    fn session_args_apply_the_flags_on_the_defaults() {
        let s = session_args(&TINY_E2E);
        assert_eq!(
            (
                s.hidden,
                s.members,
                s.planner.samples,
                s.planner.elites,
                s.planner.iterations
            ),
            (16, 2, 40, 8, 2)
        );
        assert_eq!((s.train_epochs, s.planner.horizon), (3, 2));
    }
}
