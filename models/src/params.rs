//! Plain-data parameter sets: the contract between the training code (which owns the
//! live, trainable structures) and the model file format (which stores them). Nothing here
//! computes beyond checking shapes and values; everything is a flat `Vec<f32>` in row-major
//! order, as stored on disk.

use serde::{Deserialize, Serialize};

use crate::ModelError;

/// A dense layer `y = W x + b`; `weight` is `[outputs, inputs]` row-major.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DenseParams {
    pub inputs: usize,
    pub outputs: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

impl DenseParams {
    /// Checks that the weight holds `outputs × inputs` values and the bias `outputs`, all
    /// finite; errors name the layer as `what` ("layer 2", "member 0 layer 2").
    pub fn check(&self, what: &str) -> Result<(), ModelError> {
        ModelError::check_dim(
            format!("{what} weight length"),
            self.weight.len(),
            "outputs × inputs",
            self.inputs * self.outputs,
        )?;
        ModelError::check_dim(
            format!("{what} bias length"),
            self.bias.len(),
            "outputs",
            self.outputs,
        )?;
        ModelError::check_finite(&format!("{what} weight"), &self.weight)?;
        ModelError::check_finite(&format!("{what} bias"), &self.bias)
    }
}

/// Batch normalisation over `features`, with the running statistics used in eval mode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BatchNormParams {
    pub gamma: Vec<f32>,
    pub beta: Vec<f32>,
    pub running_mean: Vec<f32>,
    pub running_var: Vec<f32>,
    pub eps: f32,
}

impl BatchNormParams {
    /// Checks that the four vectors hold `features` finite values each, the variances are
    /// not negative and `eps` is positive; errors name the layer as `what` ("batch norm 0",
    /// "member 1 batch norm 0").
    pub fn check(&self, what: &str, features: usize) -> Result<(), ModelError> {
        for (name, v) in [
            ("gamma", &self.gamma),
            ("beta", &self.beta),
            ("running_mean", &self.running_mean),
            ("running_var", &self.running_var),
        ] {
            ModelError::check_dim(
                format!("{what} {name} length"),
                v.len(),
                "the layer width",
                features,
            )?;
            ModelError::check_finite(&format!("{what} {name}"), v)?;
        }
        if let Some(i) = self.running_var.iter().position(|&v| v < 0.0) {
            return Err(ModelError::InvalidConfig {
                field: format!("{what} running_var[{i}]"),
                reason: "a variance cannot be negative".into(),
            });
        }
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return Err(ModelError::InvalidConfig {
                field: format!("{what} eps"),
                reason: format!("must be a positive finite number, got {}", self.eps),
            });
        }
        Ok(())
    }
}

/// A multilayer perceptron as in paper §IV-B-1: dense → batch norm → ReLU for every hidden
/// layer, then a linear output layer. `layers.len() == norms.len() + 1`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MlpParams {
    pub layers: Vec<DenseParams>,
    pub norms: Vec<BatchNormParams>,
}

/// Per-feature affine normalisation `z = (x - mean) / std`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

/// A learned source dynamics model: an ensemble of MLPs that map the z-scored
/// `[state, action]` to the z-scored state delta. The next state is
/// `state + target_norm.mean + target_norm.std ⊙ mlp(input_norm(state, action))`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnsembleParams {
    pub state_dim: usize,
    pub action_dim: usize,
    pub members: Vec<MlpParams>,
    /// Statistics of the `[state, action]` inputs (length `state_dim + action_dim`).
    pub input_norm: Normalizer,
    /// Statistics of the state deltas `next - state` (length `state_dim`).
    pub target_norm: Normalizer,
}

impl EnsembleParams {
    /// Hidden layer widths, read off the first member (all members share them).
    pub fn hidden_sizes(&self) -> Vec<usize> {
        self.members
            .first()
            .map(|m| m.norms.iter().map(|n| n.gamma.len()).collect())
            .unwrap_or_default()
    }

    /// Checks that every shape agrees with `state_dim`/`action_dim` and that every number is
    /// finite. Readers call this before handing parameters to a model.
    pub fn validate(&self) -> Result<(), ModelError> {
        let (d, a) = (self.state_dim, self.action_dim);
        if d == 0 || a == 0 {
            return Err(ModelError::InvalidConfig {
                field: "state_dim/action_dim".into(),
                reason: format!("both must be positive, got {d} and {a}"),
            });
        }
        if self.members.is_empty() {
            return Err(ModelError::InvalidConfig {
                field: "members".into(),
                reason: "an ensemble needs at least one member".into(),
            });
        }
        check_norm("input_norm", &self.input_norm, "state + action dims", d + a)?;
        check_norm("target_norm", &self.target_norm, "state dim", d)?;
        let hidden = self.hidden_sizes();
        for (e, m) in self.members.iter().enumerate() {
            ModelError::check_dim(
                format!("member {e} dense layer count"),
                m.layers.len(),
                format!("{} batch-norm layers + 1", m.norms.len()),
                m.norms.len() + 1,
            )?;
            let mut width = d + a;
            for (l, layer) in m.layers.iter().enumerate() {
                let what = format!("member {e} layer {l}");
                let out = hidden.get(l).copied().unwrap_or(d);
                ModelError::check_dim(
                    format!("{what} inputs"),
                    layer.inputs,
                    "previous layer width",
                    width,
                )?;
                ModelError::check_dim(
                    format!("{what} outputs"),
                    layer.outputs,
                    "the first member's width",
                    out,
                )?;
                layer.check(&what)?;
                width = layer.outputs;
            }
            for (l, bn) in m.norms.iter().enumerate() {
                let what = format!("member {e} batch norm {l}");
                bn.check(&what, hidden.get(l).copied().unwrap_or(0))?;
            }
        }
        Ok(())
    }
}

fn check_norm(what: &str, n: &Normalizer, from: &str, len: usize) -> Result<(), ModelError> {
    ModelError::check_dim(format!("{what} mean length"), n.mean.len(), from, len)?;
    ModelError::check_dim(format!("{what} std length"), n.std.len(), from, len)?;
    ModelError::check_finite(&format!("{what} mean"), &n.mean)?;
    ModelError::check_finite(&format!("{what} std"), &n.std)?;
    if let Some(i) = n.std.iter().position(|&s| s <= 0.0) {
        return Err(ModelError::InvalidConfig {
            field: format!("{what} std[{i}]"),
            reason: "a standard deviation must be positive".into(),
        });
    }
    Ok(())
}
