//! Tensor names and shapes of format version 1, derived from the metadata's sizes.
//!
//! Per member `e` (0-based) and dense layer `l` (0..=H, H = number of hidden layers):
//! `member.{e}.layer.{l}.weight` `[out, in]`, `member.{e}.layer.{l}.bias` `[out]`; per hidden
//! layer `l` (0..H): `member.{e}.bn.{l}.{gamma,beta,running_mean,running_var}` `[hidden[l]]`;
//! once: `input_norm.{mean,std}` `[D + A]`, `target_norm.{mean,std}` `[D]`.

use super::ModelMetadata;
use crate::params::{EnsembleParams, Normalizer};

/// One of the four per-feature vectors of a batch-norm layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum BnStat {
    Gamma,
    Beta,
    RunningMean,
    RunningVar,
}

impl BnStat {
    pub const ALL: [BnStat; 4] = [
        BnStat::Gamma,
        BnStat::Beta,
        BnStat::RunningMean,
        BnStat::RunningVar,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            BnStat::Gamma => "gamma",
            BnStat::Beta => "beta",
            BnStat::RunningMean => "running_mean",
            BnStat::RunningVar => "running_var",
        }
    }
}

/// Mean or standard deviation of a normaliser.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NormStat {
    Mean,
    Std,
}

impl NormStat {
    pub fn as_str(self) -> &'static str {
        match self {
            NormStat::Mean => "mean",
            NormStat::Std => "std",
        }
    }
}

/// What one tensor of the layout holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TensorRole {
    Weight {
        member: usize,
        layer: usize,
    },
    Bias {
        member: usize,
        layer: usize,
    },
    BatchNorm {
        member: usize,
        layer: usize,
        stat: BnStat,
    },
    InputNorm(NormStat),
    TargetNorm(NormStat),
}

impl TensorRole {
    /// The tensor's name in the file.
    pub fn name(&self) -> String {
        match *self {
            TensorRole::Weight { member, layer } => format!("member.{member}.layer.{layer}.weight"),
            TensorRole::Bias { member, layer } => format!("member.{member}.layer.{layer}.bias"),
            TensorRole::BatchNorm {
                member,
                layer,
                stat,
            } => format!("member.{member}.bn.{layer}.{}", stat.as_str()),
            TensorRole::InputNorm(s) => format!("input_norm.{}", s.as_str()),
            TensorRole::TargetNorm(s) => format!("target_norm.{}", s.as_str()),
        }
    }

    /// The role a name denotes, if it follows the naming grammar. Indices must be canonical
    /// decimals (no sign, no leading zeros) so that exactly one name denotes each role.
    pub fn parse(name: &str) -> Option<TensorRole> {
        let parts: Vec<&str> = name.split('.').collect();
        match parts.as_slice() {
            ["input_norm", s] => norm_stat(s).map(TensorRole::InputNorm),
            ["target_norm", s] => norm_stat(s).map(TensorRole::TargetNorm),
            ["member", e, "layer", l, "weight"] => Some(TensorRole::Weight {
                member: index(e)?,
                layer: index(l)?,
            }),
            ["member", e, "layer", l, "bias"] => Some(TensorRole::Bias {
                member: index(e)?,
                layer: index(l)?,
            }),
            ["member", e, "bn", l, s] => Some(TensorRole::BatchNorm {
                member: index(e)?,
                layer: index(l)?,
                stat: BnStat::ALL.into_iter().find(|b| b.as_str() == *s)?,
            }),
            _ => None,
        }
    }

    /// Why this role does not exist for `meta`'s sizes, if it does not.
    pub fn out_of_range(&self, meta: &ModelMetadata) -> Option<String> {
        let hidden_layers = meta.hidden.len();
        let (member, layer, layers, what) = match *self {
            TensorRole::Weight { member, layer } | TensorRole::Bias { member, layer } => (
                member,
                layer,
                hidden_layers + 1,
                "dense layers (hidden layers + 1)",
            ),
            TensorRole::BatchNorm { member, layer, .. } => (
                member,
                layer,
                hidden_layers,
                "batch-norm layers (one per hidden layer)",
            ),
            TensorRole::InputNorm(_) | TensorRole::TargetNorm(_) => return None,
        };
        if member >= meta.ensemble_size {
            return Some(format!(
                "member index {member}, but transam.ensemble_size is {}",
                meta.ensemble_size
            ));
        }
        if layer >= layers {
            return Some(format!(
                "layer index {layer}, but the metadata's transam.hidden gives {layers} {what}"
            ));
        }
        None
    }

    /// The shape this role has under `meta`'s sizes (indices assumed in range), and which
    /// metadata keys determine it.
    pub fn shape(&self, meta: &ModelMetadata) -> (Vec<u64>, &'static str) {
        let width = |i: usize| layer_width(meta, i);
        match *self {
            TensorRole::Weight { layer, .. } => (
                vec![width(layer + 1), width(layer)],
                "transam.state_dim, transam.action_dim, transam.hidden",
            ),
            TensorRole::Bias { layer, .. } => {
                (vec![width(layer + 1)], "transam.state_dim, transam.hidden")
            }
            TensorRole::BatchNorm { layer, .. } => (vec![width(layer + 1)], "transam.hidden"),
            TensorRole::InputNorm(_) => (vec![width(0)], "transam.state_dim + transam.action_dim"),
            TensorRole::TargetNorm(_) => (vec![meta.state_dim as u64], "transam.state_dim"),
        }
    }

    /// The values this role names in `params` (whose shapes must match the layout).
    pub(crate) fn data<'p>(&self, params: &'p EnsembleParams) -> &'p [f32] {
        let norm = |n: &'p Normalizer, s: NormStat| match s {
            NormStat::Mean => n.mean.as_slice(),
            NormStat::Std => n.std.as_slice(),
        };
        match *self {
            TensorRole::Weight { member, layer } => &params.members[member].layers[layer].weight,
            TensorRole::Bias { member, layer } => &params.members[member].layers[layer].bias,
            TensorRole::BatchNorm {
                member,
                layer,
                stat,
            } => {
                let bn = &params.members[member].norms[layer];
                match stat {
                    BnStat::Gamma => &bn.gamma,
                    BnStat::Beta => &bn.beta,
                    BnStat::RunningMean => &bn.running_mean,
                    BnStat::RunningVar => &bn.running_var,
                }
            }
            TensorRole::InputNorm(s) => norm(&params.input_norm, s),
            TensorRole::TargetNorm(s) => norm(&params.target_norm, s),
        }
    }
}

/// Width `i` of `[D + A, hidden..., D]`, the network's layer boundaries. Computed per
/// index rather than as a vector: a hostile header may list millions of hidden widths.
fn layer_width(meta: &ModelMetadata, i: usize) -> u64 {
    let width = match i {
        // `from_map` checked that D + A does not overflow.
        0 => meta.state_dim.saturating_add(meta.action_dim),
        i => meta.hidden.get(i - 1).copied().unwrap_or(meta.state_dim),
    };
    width as u64
}

/// Every role of the layout for `meta`, in documented order: member by member, layer by
/// layer (weight, bias, then that layer's batch norm), then the normalisers. Lazy, so a
/// caller may stop early whatever `ensemble_size` claims.
pub fn layout(meta: &ModelMetadata) -> impl Iterator<Item = TensorRole> + '_ {
    let hidden_layers = meta.hidden.len();
    (0..meta.ensemble_size)
        .flat_map(move |member| {
            (0..=hidden_layers).flat_map(move |layer| {
                let dense = [
                    TensorRole::Weight { member, layer },
                    TensorRole::Bias { member, layer },
                ];
                let norms = BnStat::ALL
                    .into_iter()
                    .filter(move |_| layer < hidden_layers)
                    .map(move |stat| TensorRole::BatchNorm {
                        member,
                        layer,
                        stat,
                    });
                dense.into_iter().chain(norms)
            })
        })
        .chain([
            TensorRole::InputNorm(NormStat::Mean),
            TensorRole::InputNorm(NormStat::Std),
            TensorRole::TargetNorm(NormStat::Mean),
            TensorRole::TargetNorm(NormStat::Std),
        ])
}

/// Number of tensors in the layout, `None` if it overflows.
pub fn layout_len(meta: &ModelMetadata) -> Option<usize> {
    let h = meta.hidden.len();
    let per_member = h.checked_mul(6)?.checked_add(2)?;
    meta.ensemble_size.checked_mul(per_member)?.checked_add(4)
}

fn norm_stat(s: &str) -> Option<NormStat> {
    match s {
        "mean" => Some(NormStat::Mean),
        "std" => Some(NormStat::Std),
        _ => None,
    }
}

/// A canonical decimal index: `0`, or digits without a leading zero.
fn index(s: &str) -> Option<usize> {
    let canonical =
        !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit()) && (s == "0" || !s.starts_with('0'));
    if canonical { s.parse().ok() } else { None }
}
