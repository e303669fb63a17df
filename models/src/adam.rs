//! The Adam optimiser (Kingma & Ba 2015) over one flat parameter vector, with PyTorch's
//! defaults (β₁ = 0.9, β₂ = 0.999, ε = 1e-8) and bias correction.

use serde::{Deserialize, Serialize};

use crate::ModelError;
use crate::float::Float;

/// Adam's moments as plain data (checkpoints resume training exactly where it stopped).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdamState {
    pub step: u32,
    pub m: Vec<f32>,
    pub v: Vec<f32>,
}

/// Adam's hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamConfig {
    /// Learning rate (paper: 1e-3 in simulation, 1e-2 on the real robot).
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

impl AdamConfig {
    /// Checks every field; the error names the field.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |field: &str, reason: String| {
            Err(ModelError::InvalidConfig {
                field: field.into(),
                reason,
            })
        };
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad(
                "lr",
                format!("must be positive and finite, got {}", self.lr),
            );
        }
        for (name, b) in [("beta1", self.beta1), ("beta2", self.beta2)] {
            if !(0.0..1.0).contains(&b) {
                return bad(name, format!("must be in [0, 1), got {b}"));
            }
        }
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return bad(
                "eps",
                format!("must be positive and finite, got {}", self.eps),
            );
        }
        Ok(())
    }
}

/// A [`Float`] with its compiled copy of Adam's update loop: [`update`] on the widest
/// vectors this CPU has. f64 runs the baseline copy (the default); f32's AVX-512 copy sits
/// with the workspace's other `#[target_feature]` code in the `packed` module, which
/// implements this trait for f32.
pub trait AdamStep: Float {
    /// [`update`] on the widest copy this CPU has; `false` when an updated parameter is
    /// not finite.
    fn adam_update(
        params: &mut [Self],
        grads: &[Self],
        m: &mut [Self],
        v: &mut [Self],
        k: &StepConsts<Self>,
    ) -> bool {
        update(params, grads, m, v, k)
    }
}

impl AdamStep for f64 {}

/// Adam's state: first and second moment estimates, one per parameter.
#[derive(Debug, Clone)]
pub struct Adam<T: Float = f32> {
    pub config: AdamConfig,
    step: u32,
    m: Vec<T>,
    v: Vec<T>,
}

impl<T: Float> Adam<T> {
    /// Fresh state for `len` parameters.
    pub fn new(config: AdamConfig, len: usize) -> Self {
        Adam {
            config,
            step: 0,
            m: vec![T::zero(); len],
            v: vec![T::zero(); len],
        }
    }

    /// Number of steps taken.
    pub fn steps(&self) -> u32 {
        self.step
    }

    /// Forgets the moments (used when parameters are replaced wholesale).
    pub fn reset(&mut self) {
        self.step = 0;
        self.m.iter_mut().for_each(|x| *x = T::zero());
        self.v.iter_mut().for_each(|x| *x = T::zero());
    }
}

impl<T: AdamStep> Adam<T> {
    /// One update `params -= lr · m̂ / (√v̂ + ε)`; `params` and `grads` have the length given
    /// at construction. Returns `false` when any updated parameter is not finite (checked in
    /// the same pass, so divergence detection costs no extra sweep over the parameters).
    pub fn step(&mut self, params: &mut [T], grads: &[T]) -> bool {
        debug_assert_eq!(params.len(), self.m.len());
        debug_assert_eq!(grads.len(), self.m.len());
        self.step = self.step.saturating_add(1);
        let c = &self.config;
        let (b1, b2) = (T::lit(c.beta1.into()), T::lit(c.beta2.into()));
        let t = self.step as i32;
        let bias1 = T::one() - b1.powi(t);
        let bias2 = T::one() - b2.powi(t);
        // Fold both bias corrections into the step size (as PyTorch does).
        let k = StepConsts {
            b1,
            b2,
            one_b1: T::one() - b1,
            one_b2: T::one() - b2,
            step_size: T::lit(c.lr.into()) / bias1,
            inv_sqrt_bias2: T::one() / bias2.sqrt(),
            eps: T::lit(c.eps.into()),
        };
        T::adam_update(params, grads, &mut self.m, &mut self.v, &k)
    }
}

/// One step's scalars of [`Adam::step`].
#[derive(Debug, Clone, Copy)]
pub struct StepConsts<T> {
    pub b1: T,
    pub b2: T,
    pub one_b1: T,
    pub one_b2: T,
    pub step_size: T,
    pub inv_sqrt_bias2: T,
    pub eps: T,
}

/// The update loop of [`Adam::step`]; `false` when an updated parameter is not finite.
/// Inlined into each caller, so [`AdamStep::adam_update`] can compile it for
/// wider vectors too: its operations (no fused multiply-add; `sqrt` and `/` correctly
/// rounded) give the same bits at any vector width.
#[inline(always)]
pub(crate) fn update<T: Float>(
    params: &mut [T],
    grads: &[T],
    m: &mut [T],
    v: &mut [T],
    k: &StepConsts<T>,
) -> bool {
    let StepConsts {
        b1,
        b2,
        one_b1,
        one_b2,
        step_size,
        inv_sqrt_bias2,
        eps,
    } = *k;
    let mut finite = true;
    // Equal-length slices: no bounds checks, so the loop vectorises.
    let len = params.len();
    let (grads, m, v) = (&grads[..len], &mut m[..len], &mut v[..len]);
    for i in 0..len {
        let g = grads[i];
        m[i] = b1 * m[i] + one_b1 * g;
        v[i] = b2 * v[i] + one_b2 * g * g;
        params[i] -= step_size * m[i] / (v[i].sqrt() * inv_sqrt_bias2 + eps);
        finite &= params[i].finite();
    }
    finite
}

impl Adam<f32> {
    /// The moments as plain data.
    pub fn state(&self) -> AdamState {
        AdamState {
            step: self.step,
            m: self.m.clone(),
            v: self.v.clone(),
        }
    }

    /// Restores moments saved by [`Adam::state`]; lengths must match this optimiser's.
    pub fn set_state(&mut self, s: &AdamState) -> Result<(), ModelError> {
        for (name, v) in [("m", &s.m), ("v", &s.v)] {
            if v.len() != self.m.len() {
                return Err(ModelError::dim(
                    format!("optimiser state {name} length"),
                    v.len(),
                    "parameter count",
                    self.m.len(),
                ));
            }
            ModelError::check_finite(&format!("optimiser state {name}"), v)?;
        }
        self.step = s.step;
        self.m.copy_from_slice(&s.m);
        self.v.copy_from_slice(&s.v);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_step_moves_each_parameter_by_lr_against_its_gradient_sign() {
        let mut adam = Adam::<f64>::new(AdamConfig::default(), 3);
        let mut p = [1.0, -2.0, 0.5];
        assert!(adam.step(&mut p, &[0.3, -4.0, 0.0]));
        assert!((p[0] - (1.0 - 1e-3)).abs() < 1e-9);
        assert!((p[1] - (-2.0 + 1e-3)).abs() < 1e-9);
        assert_eq!(p[2], 0.5);
    }

    #[test]
    fn minimises_a_quadratic() {
        let mut adam = Adam::<f64>::new(
            AdamConfig {
                lr: 0.05,
                ..Default::default()
            },
            2,
        );
        let mut p = [3.0, -1.5];
        for _ in 0..2000 {
            let g = [2.0 * (p[0] - 1.0), 2.0 * (p[1] + 0.5)];
            adam.step(&mut p, &g);
        }
        let mut q = [f64::MAX];
        let mut huge = Adam::<f64>::new(
            AdamConfig {
                lr: 0.5,
                ..Default::default()
            },
            1,
        );
        q[0] = f64::INFINITY;
        assert!(!huge.step(&mut q, &[1.0]));
        assert!(
            (p[0] - 1.0).abs() < 1e-3 && (p[1] + 0.5).abs() < 1e-3,
            "{p:?}"
        );
    }

    /// The AVX-512 copy of the update loop (when this CPU has one) gives the baseline
    /// copy's bits, parameters and moments, over several steps and a ragged length.
    #[test]
    fn every_compiled_update_gives_the_same_bits() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for len in [45_008usize, 17, 1] {
            let mut random = |scale: f32| -> Vec<f32> {
                (0..len).map(|_| rng.random_range(-scale..scale)).collect()
            };
            let p0 = random(1.0);
            let (mut pa, mut pb) = (p0.clone(), p0);
            let (mut ma, mut va) = (vec![0.0f32; len], vec![0.0f32; len]);
            let (mut mb, mut vb) = (ma.clone(), va.clone());
            for t in 1..=5 {
                let g = random(1e-2);
                let b1: f32 = 0.9;
                let b2: f32 = 0.999;
                let k = StepConsts {
                    b1,
                    b2,
                    one_b1: 1.0 - b1,
                    one_b2: 1.0 - b2,
                    step_size: 1e-3 / (1.0 - b1.powi(t)),
                    inv_sqrt_bias2: 1.0 / (1.0 - b2.powi(t)).sqrt(),
                    eps: 1e-8,
                };
                let fa = update(&mut pa, &g, &mut ma, &mut va, &k);
                let fb = f32::adam_update(&mut pb, &g, &mut mb, &mut vb, &k);
                assert!(fa && fb);
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
                assert_eq!(bits(&pa), bits(&pb), "len {len} step {t}");
                assert_eq!(bits(&ma), bits(&mb));
                assert_eq!(bits(&va), bits(&vb));
            }
        }
    }

    #[test]
    fn bad_config_names_the_field() {
        let c = AdamConfig {
            lr: -1.0,
            ..Default::default()
        };
        assert!(c.validate().unwrap_err().to_string().contains("lr"));
        let c = AdamConfig {
            beta2: 1.0,
            ..Default::default()
        };
        assert!(c.validate().unwrap_err().to_string().contains("beta2"));
    }
}
