//! Dense layers packed once for inference: `y = x Wᵀ + b` (optionally ReLU) with `W`
//! rearranged into 16-column panels after each training, so the planner's many small
//! products (≈ 60 rows per member) never re-pack the 200×200 weights.
//!
//! Why hand-written: matrixmultiply (through nalgebra) packs `W` again on every call, which
//! cost ≈ 15 % of an act() and held its products at ≈ 105 GFLOP/s at 60 rows
//! (`docs/performance.md` has the measurements). The `gemm` crate's pre-packed API is
//! `unsafe`. The kernel below is safe Rust over fixed-size arrays, compiled three times
//! (AVX-512, AVX2, baseline); the only `unsafe` is the call into a `#[target_feature]`
//! copy after the CPU was checked to have that feature ([`dispatch`]). Adam's update loop
//! ([`crate::adam::update`], safe code) gets an AVX-512 copy the same way, here (this
//! module implements [`AdamStep`] for f32), so the workspace's `unsafe` stays in this one
//! file.
//!
//! **Every path gives the same bits, and the same as before.** Each output is one fused
//! multiply-add per input, in order `p = 0, 1, …, k−1`, starting from zero, then one add of
//! the bias: exactly what matrixmultiply's FMA kernels compute for `X Wᵀ + 1·C` with C
//! holding the bias and k ≤ 256 (one k-block), which is how the layers ran before. SIMD
//! width only changes how many outputs run side by side, never the order of one output's
//! operations, and `mul_add` is correctly rounded in hardware and in software. So inference
//! does not depend on which copy a CPU runs, and sessions recorded before the packed
//! kernel replay byte for byte (tests check both).

use crate::adam::{AdamStep, StepConsts};
use crate::float::Float;

/// Outputs per panel: one AVX-512 register of f32, two of AVX2.
pub const LANES: usize = 16;
/// Rows per tile (60 and 300 rows, the planner's usual batches, are multiples of 6).
const ROWS: usize = 6;

/// One dense layer's weights in panel order, with its bias padded to whole panels.
#[derive(Debug, Clone, Default)]
pub struct PackedDense<T> {
    inputs: usize,
    outputs: usize,
    /// Panel `q` holds columns `16q..16q+16`, zero-padded. Panels come in pairs, interleaved
    /// by input (input `p`: panel 2s's 16 weights, then panel 2s+1's), so the AVX-512 tile
    /// reads one contiguous 128-byte stream (97 → 131 GFLOP/s at 6 × 200 × 32).
    panels: Vec<T>,
    bias: Vec<T>,
}

/// Which compiled copy of the kernel runs (see [`PackedDense::forward_with`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// The baseline target (SSE2 on x86-64; `mul_add` in software without FMA).
    Portable,
    /// AVX2 + FMA: the portable tiles compiled for those features.
    Avx2,
    /// AVX-512F (f32 only): six rows × two panels per tile, in intrinsics.
    Avx512,
}

impl Kernel {
    /// The fastest copy this CPU can run.
    pub fn best() -> Kernel {
        if Kernel::Avx512.available() {
            Kernel::Avx512
        } else if Kernel::Avx2.available() {
            Kernel::Avx2
        } else {
            Kernel::Portable
        }
    }

    /// `true` when this CPU has the instructions the copy was compiled for.
    pub fn available(self) -> bool {
        match self {
            Kernel::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }
}

impl<T: Float> PackedDense<T> {
    /// Input width.
    pub fn inputs(&self) -> usize {
        self.inputs
    }
    /// Output width.
    pub fn outputs(&self) -> usize {
        self.outputs
    }

    /// Packs `weight` (`outputs × inputs`, row-major, as a dense layer stores it) and
    /// `bias`, reusing this layer's allocation.
    pub fn pack(&mut self, weight: &[T], bias: &[T], inputs: usize, outputs: usize) {
        debug_assert_eq!(weight.len(), inputs * outputs);
        debug_assert_eq!(bias.len(), outputs);
        let panels = outputs.div_ceil(LANES);
        self.inputs = inputs;
        self.outputs = outputs;
        self.panels.clear();
        self.panels
            .resize(panels.div_ceil(2) * 2 * inputs * LANES, T::zero());
        self.bias.clear();
        self.bias.resize(panels * LANES, T::zero());
        self.bias[..outputs].copy_from_slice(bias);
        for (j, row) in weight.chunks_exact(inputs).enumerate() {
            let (q, lane) = (j / LANES, j % LANES);
            let pair = &mut self.panels[(q / 2) * 2 * inputs * LANES..][..2 * inputs * LANES];
            for (p, &w) in row.iter().enumerate() {
                pair[(2 * p + q % 2) * LANES + lane] = w;
            }
        }
    }

    /// Panel `q`'s pair as 16-lane rows (`2 · inputs` of them) and its half: input `p` of
    /// panel `q` is row `2p + half`.
    #[inline(always)]
    fn panel(&self, q: usize) -> (&[[T; LANES]], usize) {
        let k = self.inputs;
        let pair = &self.panels[(q / 2) * 2 * k * LANES..(q / 2 + 1) * 2 * k * LANES];
        (pair.as_chunks::<LANES>().0, q % 2)
    }
}

impl<T: PackedForward> PackedDense<T> {
    /// `out (rows × outputs) = x (rows × inputs) · Wᵀ + b`, then ReLU when `relu`, on the
    /// fastest kernel this CPU has. Slice lengths are the caller's invariant (checked in
    /// debug builds); the network's `Mlp::forward_eval` checks user-facing shapes.
    pub fn forward(&self, x: &[T], rows: usize, out: &mut [T], relu: bool) {
        self.forward_with(Kernel::best(), x, rows, out, relu);
    }

    /// [`PackedDense::forward`] on a chosen kernel; one this CPU lacks (or that has no copy
    /// for `T`: AVX-512 is f32-only) runs the next one down.
    pub fn forward_with(&self, kernel: Kernel, x: &[T], rows: usize, out: &mut [T], relu: bool) {
        debug_assert!(x.len() >= rows * self.inputs);
        debug_assert!(out.len() >= rows * self.outputs);
        let x = &x[..rows * self.inputs];
        let out = &mut out[..rows * self.outputs];
        T::packed_forward(kernel, self, x, out, relu);
    }
}

/// Single-thread AVX-512 FMA throughput in GFLOP/s, from a loop of 12 independent register
/// accumulators (no memory traffic): what this core can do whatever its caches are doing,
/// beside which a GEMM probe shows how much a shared cache costs right now. `None`
/// without AVX-512.
pub fn fma_peak_gflops() -> Option<f64> {
    #[cfg(target_arch = "x86_64")]
    {
        avx512::fma_peak_gflops()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        None
    }
}

/// A [`Float`] with its compiled copies of the packed layer: what
/// [`PackedDense::forward_with`] runs for this type.
pub trait PackedForward: Float {
    /// Runs a packed dense layer on `kernel` (f32 has an AVX-512 copy; a kernel this CPU
    /// lacks runs the next one down).
    fn packed_forward(
        kernel: Kernel,
        layer: &PackedDense<Self>,
        x: &[Self],
        out: &mut [Self],
        relu: bool,
    );
}

/// The f32 entry: AVX-512 intrinsics when asked for and present, else [`generic_forward`].
impl PackedForward for f32 {
    fn packed_forward(
        kernel: Kernel,
        layer: &PackedDense<f32>,
        x: &[f32],
        out: &mut [f32],
        relu: bool,
    ) {
        #[cfg(target_arch = "x86_64")]
        if kernel == Kernel::Avx512 && avx512::forward(layer, x, out, relu) {
            return;
        }
        generic_forward(kernel, layer, x, out, relu);
    }
}

impl PackedForward for f64 {
    fn packed_forward(
        kernel: Kernel,
        layer: &PackedDense<f64>,
        x: &[f64],
        out: &mut [f64],
        relu: bool,
    ) {
        generic_forward(kernel, layer, x, out, relu);
    }
}

/// Adam's update loop ([`crate::adam::update`]) for f32, compiled for AVX-512F when the CPU
/// has it (16 lanes of `sqrt` and `/` instead of the baseline's 4: Adam was 16 % of a
/// training epoch), else the baseline copy. Same bits either way.
impl AdamStep for f32 {
    fn adam_update(
        params: &mut [f32],
        grads: &[f32],
        m: &mut [f32],
        v: &mut [f32],
        k: &StepConsts<f32>,
    ) -> bool {
        #[cfg(target_arch = "x86_64")]
        if let Some(finite) = avx512::adam_update(params, grads, m, v, k) {
            return finite;
        }
        crate::adam::update(params, grads, m, v, k)
    }
}

/// Any [`Float`]: the portable tiles, compiled for AVX2 + FMA when asked for and present.
fn generic_forward<T: Float>(
    kernel: Kernel,
    layer: &PackedDense<T>,
    x: &[T],
    out: &mut [T],
    relu: bool,
) {
    #[cfg(target_arch = "x86_64")]
    if kernel != Kernel::Portable && avx2::forward(layer, x, out, relu) {
        return;
    }
    let _ = kernel;
    forward_tiles::<T>(layer, x, out, relu);
}

/// AVX2 + FMA: the portable tiles recompiled with those features (LLVM vectorises them).
///
/// Covers rows `$i..rows` of panel column `q` with tiles of the given heights, largest first
/// (each height as often as it fits): the AVX-512 sweep's row loop, for either tile width.
macro_rules! tiles {
    ($tile:ident, $i:ident, $layer:expr, $x:expr, $rows:expr, $q:expr, $out:expr, $relu:expr, $p:expr; $($r:expr),+) => {
        $(
            while $i + $r <= $rows {
                $tile::<{ $r }, { $p }>($layer, $x, $i, $q, $out, $relu);
                $i += $r;
            }
        )+
    };
}

/// The narrow exception to `unsafe_code = "deny"`: calling a `#[target_feature]` function is
/// `unsafe` because running it on a CPU without the feature is undefined; the call sits
/// behind the runtime check for exactly the features it was compiled with.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx2 {
    use super::{PackedDense, forward_tiles};
    use crate::float::Float;

    /// Runs the layer and returns `true`, or returns `false` when the CPU lacks AVX2 or FMA.
    pub(super) fn forward<T: Float>(
        layer: &PackedDense<T>,
        x: &[T],
        out: &mut [T],
        relu: bool,
    ) -> bool {
        if !(std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma"))
        {
            return false;
        }
        // SAFETY: the CPU has avx2 and fma (checked above), the features `sweep` is
        // compiled with; its body is safe code.
        unsafe { sweep(layer, x, out, relu) };
        true
    }

    #[target_feature(enable = "avx2,fma")]
    fn sweep<T: Float>(layer: &PackedDense<T>, x: &[T], out: &mut [T], relu: bool) {
        forward_tiles::<T>(layer, x, out, relu);
    }
}

/// AVX-512F, f32: explicit intrinsics, because LLVM's vectorisation of the portable tiles
/// at this width came and went with unrelated edits (60 → 18 GFLOP/s) while these hold
/// 12 accumulators in registers by construction. Bits equal the portable path's: one
/// `vfmadd` per input per output, in input order, from zero, then the bias added.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx512 {
    use std::arch::x86_64::{
        __m512, __mmask16, _mm512_add_ps, _mm512_fmadd_ps, _mm512_loadu_ps, _mm512_mask_storeu_ps,
        _mm512_max_ps, _mm512_reduce_add_ps, _mm512_set1_ps, _mm512_setzero_ps, _mm512_storeu_ps,
    };

    use super::{LANES, PackedDense, StepConsts};

    /// Runs Adam's update and returns whether every parameter stayed finite, or `None`
    /// when the CPU lacks AVX-512F.
    pub(super) fn adam_update(
        params: &mut [f32],
        grads: &[f32],
        m: &mut [f32],
        v: &mut [f32],
        k: &StepConsts<f32>,
    ) -> Option<bool> {
        if !std::arch::is_x86_feature_detected!("avx512f") {
            return None;
        }
        // SAFETY: the CPU has avx512f (checked above), the only feature `adam_sweep` is
        // compiled with; its body is safe code.
        Some(unsafe { adam_sweep(params, grads, m, v, k) })
    }

    #[target_feature(enable = "avx512f")]
    fn adam_sweep(
        params: &mut [f32],
        grads: &[f32],
        m: &mut [f32],
        v: &mut [f32],
        k: &StepConsts<f32>,
    ) -> bool {
        crate::adam::update(params, grads, m, v, k)
    }

    /// Runs the layer and returns `true`, or returns `false` when the CPU lacks AVX-512F.
    pub(super) fn forward(
        layer: &PackedDense<f32>,
        x: &[f32],
        out: &mut [f32],
        relu: bool,
    ) -> bool {
        if !std::arch::is_x86_feature_detected!("avx512f") {
            return false;
        }
        // SAFETY: the CPU has avx512f (checked above), the only feature `sweep` and the
        // functions it calls are compiled with.
        unsafe { sweep(layer, x, out, relu) };
        true
    }

    pub(super) fn fma_peak_gflops() -> Option<f64> {
        if !std::arch::is_x86_feature_detected!("avx512f") {
            return None;
        }
        let iters = 20_000_000;
        let mut best = f64::INFINITY;
        for _ in 0..3 {
            let t = std::time::Instant::now();
            // SAFETY: the CPU has avx512f (checked above), the feature `fma_loop` needs.
            let sum = unsafe { fma_loop(iters, std::hint::black_box(0.999)) };
            std::hint::black_box(sum);
            best = best.min(t.elapsed().as_secs_f64());
        }
        Some((iters * 12 * LANES * 2) as f64 / best / 1e9)
    }

    #[target_feature(enable = "avx512f")]
    fn fma_loop(iters: usize, m: f32) -> f32 {
        let mut acc = [_mm512_setzero_ps(); 12];
        let (mv, c) = (_mm512_set1_ps(m), _mm512_set1_ps(1e-7));
        for _ in 0..iters {
            for a in acc.iter_mut() {
                *a = _mm512_fmadd_ps(*a, mv, c);
            }
        }
        let mut sum = _mm512_setzero_ps();
        for a in acc {
            sum = _mm512_add_ps(sum, a);
        }
        _mm512_reduce_add_ps(sum)
    }

    #[target_feature(enable = "avx512f")]
    fn load(v: &[f32; LANES]) -> __m512 {
        // SAFETY: reads exactly the 16 f32 that `&[f32; 16]` guarantees are there.
        unsafe { _mm512_loadu_ps(v.as_ptr()) }
    }

    #[target_feature(enable = "avx512f")]
    fn store(v: __m512, dst: &mut [f32; LANES]) {
        // SAFETY: writes exactly the 16 f32 that `&mut [f32; 16]` guarantees are there.
        unsafe { _mm512_storeu_ps(dst.as_mut_ptr(), v) }
    }

    /// Writes lanes `0..dst.len()` of `v` (fewer than 16: a last, partial panel) with one
    /// masked store. It used to go through a 16-lane buffer and `copy_from_slice`, which
    /// is a `memcpy` call per row per partial panel: three per row of every predict at the
    /// planner's shapes (200 = 12.5 panels, 8 = half of one), ≈ 2 % of an act().
    #[target_feature(enable = "avx512f")]
    fn store_first(v: __m512, dst: &mut [f32]) {
        let width = dst.len().min(LANES);
        let mask = ((1u32 << width) - 1) as __mmask16;
        // SAFETY: the mask enables exactly lanes 0..width, and `dst` holds `width` f32 from
        // its start; masked-off lanes are neither written nor accessed (AVX-512 masked
        // stores suppress faults on them), so nothing outside `dst` is touched.
        unsafe { _mm512_mask_storeu_ps(dst.as_mut_ptr(), mask, v) }
    }

    /// Two panels (32 outputs) × 6 rows per tile, 12 rows on a lone last panel; the last
    /// rows in tiles of 4, 2 and 1.
    // `i + 1 <= rows` is the macro's height-1 case, written like the others.
    #[allow(clippy::int_plus_one)]
    #[target_feature(enable = "avx512f")]
    fn sweep(layer: &PackedDense<f32>, x: &[f32], out: &mut [f32], relu: bool) {
        let rows = x.len() / layer.inputs.max(1);
        let panels = layer.outputs.div_ceil(LANES);
        let mut q = 0;
        while q < panels {
            let mut i = 0;
            if panels - q >= 2 {
                tiles!(tile, i, layer, x, rows, q, out, relu, 2; 6, 4, 2, 1);
                q += 2;
            } else {
                tiles!(tile, i, layer, x, rows, q, out, relu, 1; 12, 4, 1);
                q += 1;
            }
        }
    }

    /// Rows `i0..i0+R` × panels `q0..q0+P`, `R·P` accumulators in registers.
    #[target_feature(enable = "avx512f")]
    fn tile<const R: usize, const P: usize>(
        layer: &PackedDense<f32>,
        x: &[f32],
        i0: usize,
        q0: usize,
        out: &mut [f32],
        relu: bool,
    ) {
        let (k, n) = (layer.inputs, layer.outputs);
        // Plain loops, not `array::from_fn`: its closures are not inlined into a
        // `#[target_feature]` function and cost 5 % of an act() as calls.
        let mut a: [&[f32]; R] = [&[]; R];
        for (r, row) in a.iter_mut().enumerate() {
            *row = &x[(i0 + r) * k..(i0 + r + 1) * k];
        }
        let mut w: [&[[f32; LANES]]; P] = [&[]; P];
        let mut half = [0usize; P];
        for q in 0..P {
            (w[q], half[q]) = layer.panel(q0 + q);
        }
        let (bias, _) = layer.bias[q0 * LANES..(q0 + P) * LANES].as_chunks::<LANES>();
        // Lengths the loop below can trust, so LLVM drops its per-input bounds checks
        // (they took the branch port the FMAs share: 61 → 80 GFLOP/s at 60 × 200 × 200).
        if a.iter().any(|s| s.len() != k) || w.iter().any(|s| s.len() != 2 * k) {
            return;
        }
        let mut acc = [[_mm512_setzero_ps(); P]; R];
        for p in 0..k {
            let mut wp = [_mm512_setzero_ps(); P];
            for q in 0..P {
                wp[q] = load(&w[q][2 * p + half[q]]);
            }
            for r in 0..R {
                let ar = _mm512_set1_ps(a[r][p]);
                for q in 0..P {
                    acc[r][q] = _mm512_fmadd_ps(ar, wp[q], acc[r][q]);
                }
            }
        }
        let zero = _mm512_setzero_ps();
        for (r, row) in acc.iter().enumerate() {
            let dst = &mut out[(i0 + r) * n..(i0 + r + 1) * n];
            for (q, &v) in row.iter().enumerate() {
                let v = _mm512_add_ps(v, load(&bias[q]));
                // max(v, 0) returns its second operand for NaN: 0, as the portable path.
                let v = if relu { _mm512_max_ps(v, zero) } else { v };
                let j0 = (q0 + q) * LANES;
                match dst[j0..].first_chunk_mut::<LANES>() {
                    Some(d) => store(v, d),
                    None => store_first(v, &mut dst[j0..]),
                }
            }
        }
    }
}

/// The portable sweep: panels one at a time, tiles of 6 rows (then 4, 2, 1).
#[inline(always)]
fn forward_tiles<T: Float>(layer: &PackedDense<T>, x: &[T], out: &mut [T], relu: bool) {
    let rows = x.len() / layer.inputs.max(1);
    let panels = layer.outputs.div_ceil(LANES);
    for q in 0..panels {
        let mut i = 0;
        while i + ROWS <= rows {
            tile::<T, ROWS, 1>(layer, x, i, q, out, relu);
            i += ROWS;
        }
        while i + 4 <= rows {
            tile::<T, 4, 1>(layer, x, i, q, out, relu);
            i += 4;
        }
        while i + 2 <= rows {
            tile::<T, 2, 1>(layer, x, i, q, out, relu);
            i += 2;
        }
        while i < rows {
            tile::<T, 1, 1>(layer, x, i, q, out, relu);
            i += 1;
        }
    }
}

/// Rows `i0..i0+R` × panels `q0..q0+P`: `R·P` accumulators of 16 lanes stay in registers
/// while `p` runs over the inputs.
#[inline(always)]
fn tile<T: Float, const R: usize, const P: usize>(
    layer: &PackedDense<T>,
    x: &[T],
    i0: usize,
    q0: usize,
    out: &mut [T],
    relu: bool,
) {
    let k = layer.inputs;
    let n = layer.outputs;
    let a: [&[T]; R] = std::array::from_fn(|r| &x[(i0 + r) * k..(i0 + r + 1) * k]);
    let w: [(&[[T; LANES]], usize); P] = std::array::from_fn(|q| layer.panel(q0 + q));
    let (bias, _) = layer.bias[q0 * LANES..(q0 + P) * LANES].as_chunks::<LANES>();
    if a.iter().any(|s| s.len() != k) || w.iter().any(|s| s.0.len() != 2 * k) {
        return; // never: lets LLVM drop the bounds checks inside the loop
    }
    let mut acc = [[[T::zero(); LANES]; P]; R];
    // Indexed on purpose: this is the shape LLVM vectorises (see below).
    #[allow(clippy::needless_range_loop)]
    for p in 0..k {
        // Operands first, then pure register arithmetic: LLVM keeps `acc` in registers and
        // turns each 16-lane row into one vector FMA only in this shape.
        let wp: [[T; LANES]; P] = std::array::from_fn(|q| w[q].0[2 * p + w[q].1]);
        let ap: [T; R] = std::array::from_fn(|r| a[r][p]);
        for r in 0..R {
            for q in 0..P {
                for l in 0..LANES {
                    acc[r][q][l] = ap[r].fma(wp[q][l], acc[r][q][l]);
                }
            }
        }
    }
    for (r, row) in acc.iter().enumerate() {
        let dst = &mut out[(i0 + r) * n..(i0 + r + 1) * n];
        for (q, lanes) in row.iter().enumerate() {
            let j0 = (q0 + q) * LANES;
            let y: [T; LANES] = std::array::from_fn(|l| {
                let v = lanes[l] + bias[q][l];
                // NaN → 0, as AVX-512's max(v, 0) does.
                if !relu || v > T::zero() { v } else { T::zero() }
            });
            if n - j0 >= LANES {
                // A whole panel: one vector store (a loop of dynamic length stays scalar).
                dst[j0..j0 + LANES].copy_from_slice(&y);
            } else {
                dst[j0..].copy_from_slice(&y[..n - j0]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random(len: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
        (0..len).map(|_| rng.random_range(-1.0f32..1.0)).collect()
    }

    /// A random layer `rows × k → n`: its input, weights and bias, drawn in that order.
    fn random_case(
        rows: usize,
        k: usize,
        n: usize,
        rng: &mut ChaCha8Rng,
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        (random(rows * k, rng), random(n * k, rng), random(n, rng))
    }

    fn packed(w: &[f32], b: &[f32], k: usize, n: usize) -> PackedDense<f32> {
        let mut layer = PackedDense::default();
        layer.pack(w, b, k, n);
        layer
    }

    /// The kernels this CPU can run.
    fn available_kernels() -> Vec<Kernel> {
        [Kernel::Portable, Kernel::Avx2, Kernel::Avx512]
            .into_iter()
            .filter(|k| k.available())
            .collect()
    }

    /// The definition: one fused multiply-add per input, in input order, from zero; then
    /// the bias added.
    fn reference(x: &[f32], w: &[f32], b: &[f32], rows: usize, k: usize, n: usize) -> Vec<f32> {
        let mut y = vec![0.0; rows * n];
        for i in 0..rows {
            for j in 0..n {
                let mut s = 0.0f32;
                for p in 0..k {
                    s = x[i * k + p].mul_add(w[j * k + p], s);
                }
                y[i * n + j] = s + b[j];
            }
        }
        y
    }

    /// The bits the layers had before this kernel: matrixmultiply through
    /// [`crate::linalg::gemm_nt`] onto the bias, at the planner's shapes.
    #[test]
    fn packed_layers_give_matrixmultiplys_bits() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for (rows, k, n) in [(60, 11, 200), (60, 200, 200), (57, 200, 8), (300, 200, 200)] {
            let (x, w, b) = random_case(rows, k, n, &mut rng);
            let mut want = Vec::with_capacity(rows * n);
            for _ in 0..rows {
                want.extend_from_slice(&b);
            }
            crate::linalg::gemm_nt(&mut want, &x, &w, rows, k, n, 1.0);
            let layer = packed(&w, &b, k, n);
            let mut got = vec![0.0; rows * n];
            layer.forward(&x, rows, &mut got, false);
            assert_same_bits(&got, &want, &format!("rows {rows} k {k} n {n}"));
        }
    }

    /// For each `(rows, k, n)` of `shapes`, a random layer and input (drawn from `seed`, in
    /// that order) and the definition's output: `check(kernel, layer, x, want, shape)` on
    /// every kernel this CPU can run.
    fn on_every_kernel(
        seed: u64,
        shapes: &[(usize, usize, usize)],
        mut check: impl FnMut(Kernel, &PackedDense<f32>, &[f32], &[f32], (usize, usize, usize)),
    ) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let kernels = available_kernels();
        for &(rows, k, n) in shapes {
            let (x, w, b) = random_case(rows, k, n, &mut rng);
            let want = reference(&x, &w, &b, rows, k, n);
            let layer = packed(&w, &b, k, n);
            for &kernel in &kernels {
                check(kernel, &layer, &x, &want, (rows, k, n));
            }
        }
    }

    /// `got` starts with `want`, bit for bit; `what` names the case.
    fn assert_same_bits(got: &[f32], want: &[f32], what: &str) {
        for (idx, (g, v)) in got.iter().zip(want).enumerate() {
            assert_eq!(g.to_bits(), v.to_bits(), "{what} at {idx}");
        }
    }

    #[test]
    fn every_kernel_gives_the_definitions_bits_at_every_shape() {
        // Row counts around the 6-row tile, widths around 16 and 32 lanes, tiny and wide k.
        let shapes = [
            (1, 1, 1),
            (5, 11, 200),
            (6, 200, 200),
            (7, 200, 16),
            (60, 11, 200),
            (13, 3, 33),
            (300, 200, 48),
            (2, 17, 15),
        ];
        on_every_kernel(7, &shapes, |kernel, layer, x, want, (rows, k, n)| {
            for relu in [false, true] {
                let mut got = vec![f32::NAN; rows * n];
                layer.forward_with(kernel, x, rows, &mut got, relu);
                let want: Vec<f32> = want
                    .iter()
                    .map(|&v| if !relu || v > 0.0 { v } else { 0.0 })
                    .collect();
                let what = format!("{kernel:?} rows {rows} k {k} n {n} relu {relu}");
                assert_same_bits(&got, &want, &what);
            }
        });
    }

    /// Partial panels are stored lane-masked: every output is written, and nothing past a
    /// row's last output (the next row's first ones) or past the last row.
    #[test]
    fn partial_panels_write_their_outputs_and_nothing_else() {
        let shapes = [
            (13, 11, 200),
            (25, 200, 8),
            (7, 5, 1),
            (3, 4, 15),
            (12, 9, 17),
        ];
        on_every_kernel(10, &shapes, |kernel, layer, x, want, (rows, k, n)| {
            let sentinel = f32::from_bits(0x7fc0_1234);
            let mut got = vec![sentinel; rows * n + LANES];
            layer.forward_with(kernel, x, rows, &mut got, false);
            assert_same_bits(&got, want, &format!("{kernel:?} {rows}x{k}->{n}"));
            assert!(
                got[rows * n..]
                    .iter()
                    .all(|v| v.to_bits() == sentinel.to_bits()),
                "{kernel:?} {rows}x{k}->{n} wrote past the last row"
            );
        });
    }

    #[test]
    fn repacking_reuses_the_layer_and_forgets_the_old_weights() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mut layer = PackedDense::default();
        let (w, b) = (random(40 * 9, &mut rng), random(40, &mut rng));
        layer.pack(&w, &b, 9, 40);
        // A narrower layer packed into the same allocation: no stale panel may leak in.
        let (w2, b2) = (random(5 * 9, &mut rng), random(5, &mut rng));
        layer.pack(&w2, &b2, 9, 5);
        let x = random(4 * 9, &mut rng);
        let mut got = vec![0.0; 4 * 5];
        layer.forward(&x, 4, &mut got, false);
        assert_eq!(got, reference(&x, &w2, &b2, 4, 9, 5));
    }
}
