//! The narrow kernel layer: GEMM and vectorised element-wise maths.
//!
//! Every op of the engine is written on top of these functions, so a second implementation
//! (another GEMM, another instruction set) plugs in here. Element-wise kernels are plain
//! loops compiled three times (AVX-512, AVX2+FMA, baseline) and picked at run time.

use std::sync::atomic::{AtomicU8, Ordering};

/// Instruction-set level detected once: 0 baseline, 1 AVX2+FMA, 2 AVX-512F (+AVX2+FMA).
static LEVEL: AtomicU8 = AtomicU8::new(u8::MAX);

// Set by tests to run a lower build of the kernels than the CPU allows (never a higher one).
// Per thread, so that a test lowering it leaves the kernels of the tests beside it alone.
#[cfg(test)]
thread_local! {
    static LEVEL_CAP: std::cell::Cell<u8> = const { std::cell::Cell::new(u8::MAX) };
}

/// The instruction-set level the kernels run at (see [`LEVEL`]): what the CPU supports,
/// lowered on the calling thread by [`with_level_cap`] in tests.
#[inline]
pub(crate) fn level() -> u8 {
    let l = cpu_level();
    #[cfg(test)]
    let l = l.min(LEVEL_CAP.with(std::cell::Cell::get));
    l
}

/// The level the CPU supports, detected once.
#[inline]
fn cpu_level() -> u8 {
    let l = LEVEL.load(Ordering::Relaxed);
    if l != u8::MAX {
        return l;
    }
    let l = detect();
    LEVEL.store(l, Ordering::Relaxed);
    l
}

/// Run `f` with the kernels of the calling thread at most at level `cap` (0 baseline,
/// 1 AVX2+FMA, 2 AVX-512), then restore the previous cap.
#[cfg(test)]
pub(crate) fn with_level_cap<T>(cap: u8, f: impl FnOnce() -> T) -> T {
    let old = LEVEL_CAP.with(|c| c.replace(cap));
    let out = f();
    LEVEL_CAP.with(|c| c.set(old));
    out
}

/// The levels a test can run the kernels at on this CPU, lowest first.
#[cfg(test)]
pub(crate) fn testable_levels() -> std::ops::RangeInclusive<u8> {
    0..=cpu_level()
}

fn detect() -> u8 {
    #[cfg(target_arch = "x86_64")]
    {
        let avx2 = std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma");
        if avx2 && std::is_x86_feature_detected!("avx512f") {
            return 2;
        }
        if avx2 {
            return 1;
        }
    }
    0
}

/// Defines a function whose body is compiled for AVX-512, AVX2+FMA and the baseline, and
/// dispatched at run time. The body must be safe code.
macro_rules! simd_fn {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident : $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$m])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn body($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                fn v512($($arg: $ty),*) $(-> $ret)? { body($($arg),*) }
                #[target_feature(enable = "avx2,fma")]
                fn v256($($arg: $ty),*) $(-> $ret)? { body($($arg),*) }
                match $crate::kernels::level() {
                    // SAFETY: the level says the CPU has these features (it is detected, and
                    // a test can only lower it).
                    2 => return unsafe { v512($($arg),*) },
                    // SAFETY: as above.
                    1 => return unsafe { v256($($arg),*) },
                    _ => {}
                }
            }
            body($($arg),*)
        }
    };
}
pub(crate) use simd_fn;

// ---------------------------------------------------------------------------------------
// GEMM
// ---------------------------------------------------------------------------------------

/// `C = alpha · op(A) · op(B) + beta · C` with row-major `C [m, n]`.
///
/// `op(A)` is `[m, k]`: `A` is stored `[m, k]`, or `[k, m]` when `ta`. `op(B)` is `[k, n]`:
/// `B` is stored `[k, n]`, or `[n, k]` when `tb`. With `beta == 0` the old contents of `C`
/// are not read (they may be anything, NaN included).
#[allow(clippy::too_many_arguments)]
pub fn gemm(
    m: usize,
    k: usize,
    n: usize,
    alpha: f32,
    a: &[f32],
    ta: bool,
    b: &[f32],
    tb: bool,
    beta: f32,
    c: &mut [f32],
) {
    assert!(a.len() >= elements(m, k), "gemm: A has {} elements, needs {m}x{k}", a.len());
    assert!(b.len() >= elements(k, n), "gemm: B has {} elements, needs {k}x{n}", b.len());
    assert!(c.len() >= elements(m, n), "gemm: C has {} elements, needs {m}x{n}", c.len());
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        scale_or_zero(&mut c[..m * n], beta);
        return;
    }
    match gemm_path(m, k, n, alpha, ta, tb) {
        GemmPath::Small => {
            small_gemm(m, k, n, alpha, a, ta, b, tb, beta, c);
            return;
        }
        GemmPath::Packed => {
            PACK_BUF.with(|cell| {
                let mut pb = PackedB::from_buffer(cell.take());
                pb.pack(k, n, b, tb);
                gemm_packed(m, a, &pb, beta, c);
                cell.set(pb.into_buffer());
            });
            return;
        }
        GemmPath::Matrixmultiply => {}
    }
    // matrixmultiply does not read C when beta == 0.
    let (rsa, csa) = if ta { (1, m) } else { (k, 1) };
    let (rsb, csb) = if tb { (1, k) } else { (n, 1) };
    let (mb, kb) = gemm_blocks(m, k, n);
    let mut p0 = 0;
    while p0 < k {
        let p1 = (p0 + kb).min(k);
        let beta_p = if p0 == 0 { beta } else { 1.0 };
        let mut i0 = 0;
        while i0 < m {
            let i1 = (i0 + mb).min(m);
            // SAFETY: the block [i0, i1) x [p0, p1) of A, [p0, p1) x [0, n) of B and
            // [i0, i1) x [0, n) of C lie inside the slices (their lengths were checked above
            // against the exact products m·k, k·n, m·n, which cannot have wrapped); C is a
            // `&mut` borrow, so it overlaps neither A nor B.
            unsafe {
                matrixmultiply::sgemm(
                    i1 - i0,
                    p1 - p0,
                    n,
                    alpha,
                    a.as_ptr().add(i0 * rsa + p0 * csa),
                    rsa as isize,
                    csa as isize,
                    b.as_ptr().add(p0 * rsb),
                    rsb as isize,
                    csb as isize,
                    beta_p,
                    c.as_mut_ptr().add(i0 * n),
                    n as isize,
                    1,
                );
            }
            i0 = i1;
        }
        p0 = p1;
    }
}

/// Elements of an `[r, c]` matrix; `usize::MAX` where the product overflows (no slice holds
/// that many `f32`, so a length check against it fails instead of passing on a wrapped
/// product).
#[inline]
fn elements(r: usize, c: usize) -> usize {
    r.saturating_mul(c)
}

/// Which code computes a [`gemm`] with `k > 0`, `m > 0`, `n > 0`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum GemmPath {
    /// The direct loops of [`small_gemm`] (engine kernels: follow the kernel level).
    Small,
    /// `B` packed into this thread's reused panel buffer and [`gemm_packed`] (engine
    /// kernels; no allocation once the buffer has grown, where matrixmultiply allocates its
    /// packing buffers on every call).
    Packed,
    /// matrixmultiply, which picks its own micro-kernel for the CPU whatever the kernel level.
    Matrixmultiply,
}

/// The path of a product: tiny ones and narrow outputs (action logits, value heads, where
/// packing would cost more than the arithmetic) take the direct loops; row-major `A` with up
/// to [`packed_rows`] rows and `alpha = 1` the packed kernel; the rest matrixmultiply.
fn gemm_path(m: usize, k: usize, n: usize, alpha: f32, ta: bool, tb: bool) -> GemmPath {
    let skinny = (n <= SKINNY && tb && !ta) || (m <= SKINNY && ta && !tb);
    if (elements(m, n).saturating_mul(k) <= SMALL_GEMM || skinny) && !(ta && tb) {
        GemmPath::Small
    } else if !ta && alpha == 1.0 && m <= packed_rows() {
        GemmPath::Packed
    } else {
        GemmPath::Matrixmultiply
    }
}

/// matrixmultiply (with its `threading` feature) spreads one product over its own threads
/// when `m·k + k·n ≥ 2^15`. The engine parallelises at a coarser grain, so products are cut
/// into blocks below that size (for up to 2^14 columns `n`; wider products keep whole rows
/// of `B`), always the same way: the blocks fix the summation order of the depth, so results
/// do not depend on `MATMUL_NUM_THREADS` either. Returns `(rows, depth)` of a block.
fn gemm_blocks(m: usize, k: usize, n: usize) -> (usize, usize) {
    const LIMIT: usize = 1 << 15;
    if m * k + k * n < LIMIT {
        return (m, k);
    }
    // Prefer splitting the depth with all rows (no re-packing of B), else split rows too.
    let kb_full_rows = (LIMIT - 1) / (m + n);
    if kb_full_rows >= 32 {
        return (m, kb_full_rows.min(k));
    }
    // At most (LIMIT − 1)/(n + 1) deep, so that one row of A with its B block stays below.
    let kb = if k * n < LIMIT / 2 { k } else { ((LIMIT / 2) / n.max(1)).max(1) };
    let kb = kb.min(((LIMIT - 1) / (n + 1)).max(1));
    let mb = ((LIMIT - 1).saturating_sub(kb * n) / kb).max(1);
    let mb = if mb >= 16 { mb / 8 * 8 } else { mb };
    (mb.min(m), kb.min(k))
}

thread_local! {
    /// Panel buffer of the packed path of [`gemm`].
    static PACK_BUF: std::cell::Cell<Vec<f32>> = const { std::cell::Cell::new(Vec::new()) };
}

/// Products whose (row-major) `A` has at most this many rows take the packed path of
/// [`gemm`]: rollout steps (`B·N` rows) and most update products. `GRDC_PACKED_ROWS`
/// overrides it (0 sends everything to matrixmultiply).
fn packed_rows() -> usize {
    static ROWS: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *ROWS.get_or_init(|| {
        std::env::var("GRDC_PACKED_ROWS").ok().and_then(|v| v.trim().parse().ok()).unwrap_or(1024)
    })
}

/// Products up to this many multiply-adds use the direct loops of [`small_gemm`].
const SMALL_GEMM: usize = 8192;
/// Outputs this narrow (value heads, action logits) use the direct loops too.
const SKINNY: usize = 8;

simd_fn! {
    /// Direct-loop GEMM for tiny products (attention over a handful of agents), same contract
    /// as [`gemm`] except that `ta && tb` is not supported.
    #[allow(clippy::too_many_arguments)]
    fn small_gemm(m: usize, k: usize, n: usize, alpha: f32, a: &[f32], ta: bool, b: &[f32], tb: bool, beta: f32, c: &mut [f32]) {
        let c = &mut c[..m * n];
        if beta == 0.0 { c.fill(0.0); } else if beta != 1.0 { c.iter_mut().for_each(|v| *v *= beta); }
        if !tb {
            for i in 0..m {
                let ci = &mut c[i * n..(i + 1) * n];
                for p in 0..k {
                    let av = alpha * if ta { a[p * m + i] } else { a[i * k + p] };
                    let bp = &b[p * n..(p + 1) * n];
                    for j in 0..n { ci[j] = av.mul_add(bp[j], ci[j]); }
                }
            }
        } else {
            for i in 0..m {
                let ai = &a[i * k..(i + 1) * k];
                for j in 0..n {
                    let bj = &b[j * k..(j + 1) * k];
                    c[i * n + j] += alpha * dot16(ai, bj);
                }
            }
        }
    }
}

/// Columns per panel of a [`PackedB`] (two AVX-512 or four AVX2 registers).
const NR: usize = 32;
/// Rows of `A` per micro-kernel call of [`gemm_packed`]: `MR × NR` accumulators are 6
/// AVX-512 or 12 AVX2 registers, enough independent chains to hide the FMA latency.
const MR: usize = 3;

/// A right-hand operand `op(B) [k, n]` rearranged once into column panels
/// `[⌈n/32⌉][k][32]` (the last panel zero-padded).
///
/// Products that reuse the same `B` many times with few rows of `A` — the recurrent weight
/// of a GRU over the steps of a sequence — then skip the per-call packing of [`gemm`], which
/// costs as much as the arithmetic when `A` has a handful of rows.
#[derive(Debug, Clone, Default)]
pub struct PackedB {
    k: usize,
    n: usize,
    data: Vec<f32>,
}

impl PackedB {
    /// Pack `op(B)`: `B` stored `[k, n]`, or `[n, k]` when `tb`.
    pub fn new(k: usize, n: usize, b: &[f32], tb: bool) -> Self {
        let mut p = Self::default();
        p.pack(k, n, b, tb);
        p
    }

    /// Re-pack into this buffer (no allocation once it is large enough).
    pub fn pack(&mut self, k: usize, n: usize, b: &[f32], tb: bool) {
        assert!(b.len() >= elements(k, n), "PackedB: B has {} elements, needs {k}x{n}", b.len());
        let panels = n.div_ceil(NR);
        self.k = k;
        self.n = n;
        // Every element is written below (values or the zero padding of the last panel), so
        // the buffer is not cleared first.
        self.data.resize(panels * k * NR, 0.0);
        for (p, panel) in self.data.chunks_exact_mut(k * NR).enumerate() {
            let j0 = p * NR;
            let w = NR.min(n - j0);
            if tb {
                // Row j of the stored B is column j of op(B): read it contiguously.
                for jj in 0..NR {
                    if jj < w {
                        let col = &b[(j0 + jj) * k..(j0 + jj + 1) * k];
                        for (dst, &v) in panel.chunks_exact_mut(NR).zip(col) {
                            dst[jj] = v;
                        }
                    } else {
                        panel.chunks_exact_mut(NR).for_each(|dst| dst[jj] = 0.0);
                    }
                }
            } else {
                for (kk, dst) in panel.chunks_exact_mut(NR).enumerate() {
                    dst[..w].copy_from_slice(&b[kk * n + j0..kk * n + j0 + w]);
                    dst[w..].fill(0.0);
                }
            }
        }
    }

    /// Length of the packed buffer for `op(B) [k, n]`.
    pub fn packed_len(k: usize, n: usize) -> usize {
        n.div_ceil(NR) * k * NR
    }

    /// An empty packing that will reuse `buf` (of [`PackedB::packed_len`] elements, as from
    /// a buffer pool) for its panels.
    pub fn from_buffer(buf: Vec<f32>) -> Self {
        Self { k: 0, n: 0, data: buf }
    }

    /// The panel buffer, to give back to a pool.
    pub fn into_buffer(self) -> Vec<f32> {
        self.data
    }

    /// `(k, n)` of `op(B)`.
    pub fn dims(&self) -> (usize, usize) {
        (self.k, self.n)
    }
}

/// `C = A · op(B) + beta · C` with row-major `A [m, k]`, `C [m, n]` and a packed `op(B)`.
/// Each output element is one sequential sum over `p = 0..k` of `a[i,p]·b[p,j]` (fused
/// multiply-adds), so results do not depend on `m` or on the row's position in `A`.
pub fn gemm_packed(m: usize, a: &[f32], b: &PackedB, beta: f32, c: &mut [f32]) {
    let (k, n) = b.dims();
    assert!(a.len() >= elements(m, k), "gemm_packed: A has {} elements, needs {m}x{k}", a.len());
    assert!(c.len() >= elements(m, n), "gemm_packed: C has {} elements, needs {m}x{n}", c.len());
    if m == 0 || n == 0 {
        return;
    }
    packed_kernel(m, k, n, a, &b.data, beta, c);
}

simd_fn! {
    /// Body of [`gemm_packed`]: `MR × NR` register blocks over the panels.
    fn packed_kernel(m: usize, k: usize, n: usize, a: &[f32], panels: &[f32], beta: f32, c: &mut [f32]) {
        for (p, panel) in panels.chunks_exact(k * NR).enumerate() {
            let j0 = p * NR;
            let w = NR.min(n - j0);
            let mut i0 = 0;
            while i0 + MR <= m {
                packed_block::<MR>(i0, k, n, j0, w, a, panel, beta, c);
                i0 += MR;
            }
            match m - i0 {
                2 => packed_block::<2>(i0, k, n, j0, w, a, panel, beta, c),
                1 => packed_block::<1>(i0, k, n, j0, w, a, panel, beta, c),
                _ => {}
            }
        }
    }
}

/// Rows `i0..i0+R` of `C` in the columns `j0..j0+w` of one panel.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn packed_block<const R: usize>(
    i0: usize,
    k: usize,
    n: usize,
    j0: usize,
    w: usize,
    a: &[f32],
    panel: &[f32],
    beta: f32,
    c: &mut [f32],
) {
    let acc = packed_dots::<R>(&a[i0 * k..(i0 + R) * k], &panel[..k * NR]);
    for (r, acc) in acc.iter().enumerate() {
        let dst = &mut c[(i0 + r) * n + j0..(i0 + r) * n + j0 + w];
        if beta == 0.0 {
            dst.copy_from_slice(&acc[..w]);
        } else if beta == 1.0 {
            for (d, v) in dst.iter_mut().zip(acc) {
                *d += v;
            }
        } else {
            for (d, v) in dst.iter_mut().zip(acc) {
                *d = beta.mul_add(*d, *v);
            }
        }
    }
}

/// The `R × NR` block `Σ_p a[r, p] · panel[p, j]` of `R` rows `a` (`[R, k]`) against one
/// panel (`[k, NR]`), each element one sequential chain of fused multiply-adds over `p`
/// starting from `+0` (so every build below gives the same bits).
#[inline(always)]
fn packed_dots<const R: usize>(a: &[f32], panel: &[f32]) -> [[f32; NR]; R] {
    let k = panel.len() / NR;
    assert!(a.len() >= R * k, "packed_dots: A has {} elements, needs {R}x{k}", a.len());
    #[cfg(target_arch = "x86_64")]
    if level() >= 1 {
        // SAFETY: the CPU has AVX2 and FMA (level ≥ 1); `a` holds `R·k` and `panel` `k·NR`
        // values (asserted above and by the definition of `k`).
        return unsafe { packed_dots_avx2::<R>(a.as_ptr(), panel.as_ptr(), k) };
    }
    packed_dots_portable::<R>(a, panel)
}

/// [`packed_dots`] in portable code (any CPU; the same chains in the same order).
#[inline(always)]
fn packed_dots_portable<const R: usize>(a: &[f32], panel: &[f32]) -> [[f32; NR]; R] {
    let k = panel.len() / NR;
    let rows: [&[f32]; R] = std::array::from_fn(|r| &a[r * k..(r + 1) * k]);
    let mut acc = [[0.0f32; NR]; R];
    for (kk, bp) in panel.chunks_exact(NR).enumerate() {
        for r in 0..R {
            let av = rows[r][kk];
            for j in 0..NR {
                acc[r][j] = av.mul_add(bp[j], acc[r][j]);
            }
        }
    }
    acc
}

/// [`packed_dots`] with AVX2 registers: the `R × 4` accumulators (12 of the 16 registers
/// at `R = 3`), the broadcast rows and one panel vector at a time stay in registers for the
/// whole depth. The portable loop above, compiled for AVX2 or AVX-512, stored every
/// accumulator to the stack on every step of `p` (2× slower: the stores, not the
/// multiply-adds, set the pace).
///
/// # Safety
/// The CPU must support AVX2 and FMA; `a` must point to `R·k` and `panel` to `k·NR`
/// readable `f32`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn packed_dots_avx2<const R: usize>(
    a: *const f32,
    panel: *const f32,
    k: usize,
) -> [[f32; NR]; R] {
    use std::arch::x86_64::{
        __m256, _mm256_broadcast_ss, _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_setzero_ps,
        _mm256_storeu_ps,
    };
    const V: usize = NR / 8;
    let mut acc: [[__m256; V]; R] = [[_mm256_setzero_ps(); V]; R];
    for kk in 0..k {
        // SAFETY: `kk < k`, so `a[r·k + kk]` and `panel[kk·NR .. kk·NR + NR]` are in bounds.
        unsafe {
            let av: [__m256; R] = std::array::from_fn(|r| _mm256_broadcast_ss(&*a.add(r * k + kk)));
            let bp = panel.add(kk * NR);
            for v in 0..V {
                let b = _mm256_loadu_ps(bp.add(8 * v));
                for r in 0..R {
                    acc[r][v] = _mm256_fmadd_ps(av[r], b, acc[r][v]);
                }
            }
        }
    }
    let mut out = [[0.0f32; NR]; R];
    for r in 0..R {
        for v in 0..V {
            // SAFETY: `out[r]` has `NR = 8·V` elements.
            unsafe { _mm256_storeu_ps(out[r].as_mut_ptr().add(8 * v), acc[r][v]) };
        }
    }
    out
}

fn scale_or_zero(c: &mut [f32], beta: f32) {
    if beta == 0.0 {
        c.fill(0.0);
    } else {
        c.iter_mut().for_each(|x| *x *= beta);
    }
}

// ---------------------------------------------------------------------------------------
// Scalar maths written to vectorise
// ---------------------------------------------------------------------------------------

/// `exp(x)` by range reduction `x = n·ln2 + r` and a degree-6 polynomial on
/// `|r| ≤ ln2/2` (relative error < 2e-7 on `[-87, 88]`; 0 below, +inf above).
#[inline(always)]
pub fn exp_approx(x: f32) -> f32 {
    #[inline(always)]
    fn fma(a: f32, b: f32, c: f32) -> f32 {
        a * b + c
    }
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    const SHIFT: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer
    let xc = x.clamp(-87.0, 88.0);
    let t = fma(xc, LOG2E, SHIFT);
    let nf = t - SHIFT;
    let r = fma(nf, -LN2_HI, xc);
    let r = fma(nf, -LN2_LO, r);
    let mut p: f32 = 1.0 / 720.0;
    p = fma(p, r, 1.0 / 120.0);
    p = fma(p, r, 1.0 / 24.0);
    p = fma(p, r, 1.0 / 6.0);
    p = fma(p, r, 0.5);
    p = fma(p, r, 1.0);
    p = fma(p, r, 1.0);
    let n = (t.to_bits() as i32).wrapping_sub(0x4B40_0000);
    let scale = f32::from_bits(((n + 127) << 23) as u32);
    let y = p * scale;
    if x < -87.0 {
        0.0
    } else if x > 88.0 {
        f32::INFINITY
    } else {
        y
    }
}

/// `tanh(x)` as a 13/6 rational approximation on `|x| ≤ 7.9` (error a few ulp), ±1 beyond.
#[inline(always)]
#[allow(clippy::excessive_precision)] // minimax coefficients as published
pub fn tanh_approx(x: f32) -> f32 {
    #[inline(always)]
    fn fma(a: f32, b: f32, c: f32) -> f32 {
        a * b + c
    }
    let xc = x.clamp(-7.905_311, 7.905_311);
    let x2 = xc * xc;
    let mut p = -2.760_768_5e-16f32;
    p = fma(p, x2, 2.000_187_9e-13);
    p = fma(p, x2, -8.604_671_5e-11);
    p = fma(p, x2, 5.122_297e-8);
    p = fma(p, x2, 1.485_722_4e-5);
    p = fma(p, x2, 6.372_619_3e-4);
    p = fma(p, x2, 4.893_524_6e-3);
    let p = p * xc;
    let mut q = 1.198_258_4e-6f32;
    q = fma(q, x2, 1.185_347_1e-4);
    q = fma(q, x2, 2.268_434_6e-3);
    q = fma(q, x2, 4.893_525e-3);
    let y = p / q;
    if x.abs() < 4e-4 { x } else { y }
}

/// The logistic function `1 / (1 + exp(-x))`.
#[inline(always)]
pub fn sigmoid_approx(x: f32) -> f32 {
    1.0 / (1.0 + exp_approx(-x))
}

/// `ln(x)` for `x > 0` by exponent extraction and a polynomial in `(m-1)/(m+1)`
/// (relative error ~1e-7); `-inf` at 0, NaN below. A subnormal `x` is scaled by `2^23`
/// first (and `23 ln 2` taken off), so the exponent extraction sees a normal number; normal
/// inputs take the same operations as without the scaling.
#[inline(always)]
pub fn ln_approx(x: f32) -> f32 {
    #[inline(always)]
    fn fma(a: f32, b: f32, c: f32) -> f32 {
        a * b + c
    }
    let subnormal = x < f32::MIN_POSITIVE;
    let xs = if subnormal { x * 8_388_608.0 } else { x };
    let bits = xs.to_bits() as i32;
    // Normalise the mantissa to [sqrt(1/2), sqrt(2)).
    let off = 0x3f35_04f3i32; // bits of sqrt(1/2)
    let e = (bits.wrapping_sub(off)) >> 23;
    let mbits = bits.wrapping_sub(e << 23);
    let m = f32::from_bits(mbits as u32);
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    // atanh series: ln(m) = 2 (s + s^3/3 + s^5/5 + s^7/7 + s^9/9)
    let mut p: f32 = 1.0 / 9.0;
    p = fma(p, s2, 1.0 / 7.0);
    p = fma(p, s2, 1.0 / 5.0);
    p = fma(p, s2, 1.0 / 3.0);
    p = fma(p, s2, 1.0);
    let lnm = 2.0 * s * p;
    let e = if subnormal { e - 23 } else { e };
    let y = fma(e as f32, std::f32::consts::LN_2, lnm);
    if x > 0.0 && x < f32::INFINITY {
        y
    } else if x == 0.0 {
        f32::NEG_INFINITY
    } else if x == f32::INFINITY {
        x
    } else {
        f32::NAN
    }
}

// ---------------------------------------------------------------------------------------
// Slice kernels
// ---------------------------------------------------------------------------------------

simd_fn! {
    /// `y = exp(x)`.
    pub fn exp_slice(x: &[f32], y: &mut [f32]) {
        for (y, &x) in y.iter_mut().zip(x) { *y = exp_approx(x); }
    }
}

simd_fn! {
    /// `y = tanh(x)`.
    pub fn tanh_slice(x: &[f32], y: &mut [f32]) {
        for (y, &x) in y.iter_mut().zip(x) { *y = tanh_approx(x); }
    }
}

simd_fn! {
    /// `y = sigmoid(x)`.
    pub fn sigmoid_slice(x: &[f32], y: &mut [f32]) {
        for (y, &x) in y.iter_mut().zip(x) { *y = sigmoid_approx(x); }
    }
}

simd_fn! {
    /// `y = ln(x)`.
    pub fn ln_slice(x: &[f32], y: &mut [f32]) {
        for (y, &x) in y.iter_mut().zip(x) { *y = ln_approx(x); }
    }
}

simd_fn! {
    /// `x += y`.
    pub fn add_assign(x: &mut [f32], y: &[f32]) {
        for (x, &y) in x.iter_mut().zip(y) { *x += y; }
    }
}

simd_fn! {
    /// `x += a · y`.
    pub fn axpy(x: &mut [f32], a: f32, y: &[f32]) {
        for (x, &y) in x.iter_mut().zip(y) { *x = a.mul_add(y, *x); }
    }
}

simd_fn! {
    /// Column sums of `x [rows, cols]` written (`acc == false`) or added (`acc == true`) to `out [cols]`.
    pub fn col_sum(x: &[f32], cols: usize, out: &mut [f32], acc: bool) {
        if !acc { out[..cols].fill(0.0); }
        for row in x.chunks_exact(cols) {
            for (o, &v) in out[..cols].iter_mut().zip(row) { *o += v; }
        }
    }
}

simd_fn! {
    /// `y[r, :] = x[r, :] + b` for every row; `b` has `cols` elements.
    pub fn add_row_bias(y: &mut [f32], b: &[f32], cols: usize) {
        for row in y.chunks_exact_mut(cols) {
            for (v, &b) in row.iter_mut().zip(b) { *v += b; }
        }
    }
}

/// Dot product with 16 partial sums (vectorisable, fixed order); inline it into a
/// `simd_fn!` body.
#[inline(always)]
pub fn dot16(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 16];
    let n = a.len().min(b.len());
    let chunks = n / 16;
    for (ca, cb) in a[..chunks * 16].chunks_exact(16).zip(b[..chunks * 16].chunks_exact(16)) {
        for i in 0..16 {
            acc[i] = ca[i].mul_add(cb[i], acc[i]);
        }
    }
    let mut s = 0.0f32;
    for i in chunks * 16..n {
        s = a[i].mul_add(b[i], s);
    }
    reduce16(acc) + s
}

/// Tree sum of 16 lanes (log depth, fixed order).
#[inline(always)]
pub fn reduce16(acc: [f32; 16]) -> f32 {
    let s8: [f32; 8] = std::array::from_fn(|i| acc[i] + acc[i + 8]);
    let s4: [f32; 4] = std::array::from_fn(|i| s8[i] + s8[i + 4]);
    let s2: [f32; 2] = [s4[0] + s4[2], s4[1] + s4[3]];
    s2[0] + s2[1]
}

simd_fn! {
    /// Sum of the elements: 16 partial sums over 16-element chunks, then their sum (fixed
    /// order, so the result does not depend on the instruction set).
    pub fn sum(x: &[f32]) -> f32 {
        let mut acc = [0.0f32; 16];
        let chunks = x.chunks_exact(16);
        let rest = chunks.remainder();
        for c in chunks {
            for i in 0..16 { acc[i] += c[i]; }
        }
        let mut t = reduce16(acc);
        for &v in rest { t += v; }
        t
    }
}

simd_fn! {
    /// Layer normalisation of the rows of `x [rows, c]`: `xhat = (x − μ)·rstd`,
    /// `rstd = 1/√(σ² + eps)` (biased variance), `y = xhat ⊙ γ + β` (`gamma`/`beta` empty:
    /// none). Sums use the fixed 16-lane order of [`sum`].
    #[allow(clippy::too_many_arguments)]
    pub fn layer_norm_rows(x: &[f32], c: usize, gamma: &[f32], beta: &[f32], eps: f32, y: &mut [f32], xhat: &mut [f32], rstd: &mut [f32]) {
        let inv_c = 1.0 / c as f32;
        for (r, ((xr, yr), hr)) in x.chunks_exact(c).zip(y.chunks_exact_mut(c)).zip(xhat.chunks_exact_mut(c)).enumerate() {
            let mean = sum(xr) * inv_c;
            for (h, &v) in hr.iter_mut().zip(xr) { *h = v - mean; }
            let var = dot16(hr, hr) * inv_c;
            let rs = 1.0 / (var + eps).sqrt();
            rstd[r] = rs;
            for h in hr.iter_mut() { *h *= rs; }
            match (gamma.is_empty(), beta.is_empty()) {
                (false, false) => for j in 0..c { yr[j] = hr[j].mul_add(gamma[j], beta[j]); },
                (false, true) => for j in 0..c { yr[j] = hr[j] * gamma[j]; },
                (true, false) => for j in 0..c { yr[j] = hr[j] + beta[j]; },
                (true, true) => yr.copy_from_slice(hr),
            }
        }
    }
}

simd_fn! {
    /// Backward of [`layer_norm_rows`] with respect to `x`: with `ĝ = g ⊙ γ`,
    /// `dx = rstd · (ĝ − mean(ĝ) − xhat · mean(ĝ ⊙ xhat))`, written (`first`) or added;
    /// `gh` is a `c`-element scratch row.
    #[allow(clippy::too_many_arguments)]
    pub fn layer_norm_backward_rows(g: &[f32], xhat: &[f32], rstd: &[f32], gamma: &[f32], c: usize, first: bool, gh: &mut [f32], dx: &mut [f32]) {
        let inv_c = 1.0 / c as f32;
        for (r, ((gr, xr), dr)) in g.chunks_exact(c).zip(xhat.chunks_exact(c)).zip(dx.chunks_exact_mut(c)).enumerate() {
            if gamma.is_empty() { gh.copy_from_slice(gr); } else { for j in 0..c { gh[j] = gr[j] * gamma[j]; } }
            let mean_g = sum(gh) * inv_c;
            let mean_gx = dot16(gh, xr) * inv_c;
            let s = rstd[r];
            if first {
                for j in 0..c { dr[j] = s * (gh[j] - mean_g - xr[j] * mean_gx); }
            } else {
                for j in 0..c { dr[j] += s * (gh[j] - mean_g - xr[j] * mean_gx); }
            }
        }
    }
}

simd_fn! {
    /// `acc[j] (+)= Σ_r a[r, j] · b[r, j]` over the rows of `a, b [rows, c]` (written when
    /// `first`).
    pub fn col_dot(a: &[f32], b: &[f32], c: usize, first: bool, acc: &mut [f32]) {
        if first { acc.fill(0.0); }
        for (ar, br) in a.chunks_exact(c).zip(b.chunks_exact(c)) {
            for j in 0..c { acc[j] = ar[j].mul_add(br[j], acc[j]); }
        }
    }
}

simd_fn! {
    /// Dot product.
    pub fn dot(a: &[f32], b: &[f32]) -> f32 {
        dot16(a, b)
    }
}

simd_fn! {
    /// `Σ (x − μ)²` with 16 partial sums (fixed order, as [`dot16`]).
    pub fn sum_sq_dev(x: &[f32], mu: f32) -> f32 {
        let mut acc = [0.0f32; 16];
        let chunks = x.chunks_exact(16);
        let rest = chunks.remainder();
        for c in chunks {
            for i in 0..16 {
                let d = c[i] - mu;
                acc[i] = d.mul_add(d, acc[i]);
            }
        }
        let mut s = 0.0f32;
        for &v in rest {
            let d = v - mu;
            s = d.mul_add(d, s);
        }
        reduce16(acc) + s
    }
}

simd_fn! {
    /// `y = act(y + b)` row by row (`b` has `cols` elements; no bias if empty);
    /// `act`: 0 identity, 1 ReLU, 2 tanh.
    pub fn bias_act(y: &mut [f32], b: &[f32], cols: usize, act: u8) {
        for row in y.chunks_exact_mut(cols) {
            if !b.is_empty() {
                for (v, &bb) in row.iter_mut().zip(b) { *v += bb; }
            }
            match act {
                1 => for v in row.iter_mut() { *v = v.max(0.0); },
                2 => for v in row.iter_mut() { *v = tanh_approx(*v); },
                _ => {}
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    proptest::proptest! {
        /// Every block of a product with `n ≤ 2^14` columns stays below matrixmultiply's
        /// threading threshold (`m·k + k·n < 2^15`), so that no product spreads over
        /// matrixmultiply's threads and `MATMUL_NUM_THREADS` cannot change a result.
        #[test]
        fn gemm_blocks_stay_below_the_threading_threshold(
            m in 1usize..5000, k in 1usize..40_000, n in 1usize..=(1 << 14),
        ) {
            let (mb, kb) = gemm_blocks(m, k, n);
            proptest::prop_assert!((1..=m).contains(&mb) && (1..=k).contains(&kb), "{mb} {kb}");
            proptest::prop_assert!(mb * kb + kb * n < 1 << 15, "{m}x{k}x{n}: block {mb}x{kb}");
        }
    }

    /// The edge a random draw rarely hits: one column, a deep product, many rows (a value
    /// head's weight gradient over a large minibatch).
    #[test]
    fn a_deep_one_column_product_is_blocked_below_the_threshold() {
        for (m, k, n) in [(1023, 16384, 1), (4096, 40_000, 1), (2000, 20_000, 2)] {
            let (mb, kb) = gemm_blocks(m, k, n);
            assert!(mb * kb + kb * n < 1 << 15, "{m}x{k}x{n}: block {mb}x{kb}");
        }
    }

    /// Uniform values in `[-0.5, 0.5)` from a linear congruential stream.
    fn uniform_stream(mut seed: u32) -> impl FnMut() -> f32 {
        move || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        }
    }

    /// The bits of `v`, every NaN as the one canonical quiet NaN (payloads may differ).
    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| if x.is_nan() { 0x7fc0_0000 } else { x.to_bits() }).collect()
    }

    /// `f` run at every kernel level this CPU supports gives bitwise the result of the
    /// baseline build (NaN payloads aside).
    fn same_bits_at_every_level(what: &str, f: impl Fn() -> Vec<f32>) {
        let base = bits(&with_level_cap(0, &f));
        for l in testable_levels() {
            assert_eq!(bits(&with_level_cap(l, &f)), base, "{what}: level {l} vs baseline");
        }
    }

    /// `len` values: uniform in `[-4, 4)` with signed zeros, a subnormal and values beyond
    /// the clamps of the approximations mixed in.
    fn mixed_values(len: usize, seed: u32) -> Vec<f32> {
        let mut rnd = uniform_stream(seed);
        let special = [0.0, -0.0, 1e-40, -1e-40, 95.0, -95.0, 1e-4, -3e-4];
        (0..len)
            .map(|i| if i % 7 == 3 { special[(i / 7) % special.len()] } else { 8.0 * rnd() })
            .collect()
    }

    #[test]
    fn level_cap_lowers_the_level_on_this_thread_only() {
        let cpu = cpu_level();
        assert_eq!(with_level_cap(0, level), 0);
        assert_eq!(with_level_cap(u8::MAX, level), cpu, "a cap never raises the level");
        with_level_cap(0, || {
            let other = std::thread::spawn(level).join().unwrap();
            assert_eq!(other, cpu, "another thread keeps the detected level");
        });
        assert_eq!(level(), cpu, "the cap is restored");
    }

    /// An element-wise kernel `y = f(x)`.
    type UnaryKernel = fn(&[f32], &mut [f32]);

    #[test]
    fn slice_kernels_give_the_same_bits_at_every_level_and_length() {
        for len in 0..=33usize {
            let x = mixed_values(len, 11 + len as u32);
            let y0 = mixed_values(len, 97 + len as u32);
            let pos: Vec<f32> = x.iter().map(|v| v.abs()).collect();
            let unary: [(&str, UnaryKernel, &[f32]); 4] = [
                ("exp", exp_slice, &x),
                ("tanh", tanh_slice, &x),
                ("sigmoid", sigmoid_slice, &x),
                ("ln", ln_slice, &pos),
            ];
            for (name, f, input) in unary {
                same_bits_at_every_level(&format!("{name} len {len}"), || {
                    let mut y = vec![f32::NAN; len];
                    f(input, &mut y);
                    y
                });
            }
            same_bits_at_every_level(&format!("add_assign len {len}"), || {
                let mut out = y0.clone();
                add_assign(&mut out, &x);
                out
            });
            same_bits_at_every_level(&format!("axpy len {len}"), || {
                let mut out = y0.clone();
                axpy(&mut out, -0.37, &x);
                out
            });
            same_bits_at_every_level(&format!("reductions len {len}"), || {
                vec![sum(&x), dot(&x, &y0), sum_sq_dev(&x, 0.3), dot(&x, &y0[..len / 2])]
            });
        }
    }

    #[test]
    fn row_kernels_give_the_same_bits_at_every_level_and_shape() {
        for rows in [0usize, 1, 2, 3, 5] {
            for c in [1usize, 2, 7, 8, 15, 16, 17, 31, 32, 33] {
                let len = rows * c;
                let x = mixed_values(len, 5 + len as u32);
                let g = mixed_values(len, 6 + c as u32);
                let b = mixed_values(c, 7);
                let gamma = mixed_values(c, 8);
                let shape = format!("{rows}x{c}");
                for acc in [false, true] {
                    same_bits_at_every_level(&format!("col_sum {shape} acc {acc}"), || {
                        let mut out = b.clone();
                        col_sum(&x, c, &mut out, acc);
                        out
                    });
                    same_bits_at_every_level(&format!("col_dot {shape} first {acc}"), || {
                        let mut out = b.clone();
                        col_dot(&x, &g, c, acc, &mut out);
                        out
                    });
                }
                same_bits_at_every_level(&format!("add_row_bias {shape}"), || {
                    let mut y = x.clone();
                    add_row_bias(&mut y, &b, c);
                    y
                });
                for act in 0..3u8 {
                    for bias in [&b[..], &[]] {
                        same_bits_at_every_level(&format!("bias_act {shape} act {act}"), || {
                            let mut y = x.clone();
                            bias_act(&mut y, bias, c, act);
                            y
                        });
                    }
                }
                for (gm, bt) in [(&gamma[..], &b[..]), (&gamma, &[]), (&[], &b), (&[], &[])] {
                    let what = format!("layer norm {shape} γ {} β {}", gm.len(), bt.len());
                    same_bits_at_every_level(&what, || {
                        let (mut y, mut xhat, mut rstd) =
                            (vec![0.0; len], vec![0.0; len], vec![0.0; rows]);
                        layer_norm_rows(&x, c, gm, bt, 1e-5, &mut y, &mut xhat, &mut rstd);
                        let mut out = [y, xhat.clone(), rstd.clone()].concat();
                        for first in [true, false] {
                            let (mut gh, mut dx) = (vec![0.0; c], x.clone());
                            layer_norm_backward_rows(
                                &g, &xhat, &rstd, gm, c, first, &mut gh, &mut dx,
                            );
                            out.extend(dx);
                        }
                        out
                    });
                }
            }
        }
    }

    /// The engine's GEMM paths give the baseline's bits at every level. Products that
    /// matrixmultiply computes are left out: the level does not reach its micro-kernels
    /// (docs/engine.md says where its bits may differ between machines).
    #[test]
    fn gemm_paths_give_the_same_bits_at_every_level_and_shape() {
        // Shapes of the direct loops, the skinny outputs and the packed kernel (every row
        // remainder of MR, panel widths below, at and above NR).
        let dims = [0usize, 1, 2, 3, 4, 7, 8, 16, 17, 31, 32, 33];
        let mut rnd = uniform_stream(23);
        let mut checked = std::collections::BTreeMap::new();
        for &m in &dims {
            for &k in &[0usize, 1, 3, 8, 17, 33] {
                for &n in &dims {
                    let a: Vec<f32> = (0..m * k).map(|_| rnd()).collect();
                    let b: Vec<f32> = (0..k * n).map(|_| rnd()).collect();
                    let c0: Vec<f32> = (0..m * n).map(|_| rnd()).collect();
                    for (ta, tb) in [(false, false), (true, false), (false, true)] {
                        for (alpha, beta) in [(1.0, 0.0), (1.0, 1.0), (0.5, 0.25)] {
                            let path = gemm_path(m, k, n, alpha, ta, tb);
                            *checked.entry(format!("{path:?}")).or_insert(0) += 1;
                            if path == GemmPath::Matrixmultiply {
                                continue;
                            }
                            let what =
                                format!("gemm {m}x{k}x{n} ta {ta} tb {tb} α {alpha} β {beta}");
                            same_bits_at_every_level(&what, || {
                                let mut c = c0.clone();
                                gemm(m, k, n, alpha, &a, ta, &b, tb, beta, &mut c);
                                c
                            });
                        }
                    }
                    if k == 0 {
                        continue;
                    }
                    for tb in [false, true] {
                        let pb = PackedB::new(k, n, &b, tb);
                        for beta in [0.0f32, 1.0, 0.5] {
                            let what = format!("gemm_packed {m}x{k}x{n} tb {tb} β {beta}");
                            same_bits_at_every_level(&what, || {
                                let mut c = c0.clone();
                                gemm_packed(m, &a, &pb, beta, &mut c);
                                c
                            });
                        }
                    }
                }
            }
        }
        // Every engine path is reached by many shapes (the counts include empty products).
        assert!(checked.get("Small").is_some_and(|&c| c > 500), "{checked:?}");
        assert!(checked.get("Packed").is_some_and(|&c| c > 100), "{checked:?}");
    }

    #[test]
    fn packed_micro_kernels_agree_bitwise_for_every_depth_and_row_count() {
        #[cfg(target_arch = "x86_64")]
        if level() >= 1 {
            fn check<const R: usize>(k: usize) {
                let a: Vec<f32> =
                    (0..R * k).map(|i| ((i * 7919) % 211) as f32 / 97.0 - 1.0).collect();
                let panel: Vec<f32> =
                    (0..k * NR).map(|i| ((i * 104_729) % 193) as f32 / 89.0 - 1.0).collect();
                let portable = packed_dots_portable::<R>(&a, &panel);
                // SAFETY: AVX2 and FMA are present (level ≥ 1); `a` holds R·k and `panel`
                // k·NR values.
                let simd = unsafe { packed_dots_avx2::<R>(a.as_ptr(), panel.as_ptr(), k) };
                let flat = |x: &[[f32; NR]; R]| {
                    x.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>()
                };
                assert_eq!(flat(&simd), flat(&portable), "R {R} k {k}");
            }
            for k in 0..=33 {
                check::<1>(k);
                check::<2>(k);
                check::<3>(k);
            }
        }
    }

    #[cfg(target_pointer_width = "64")]
    #[test]
    #[should_panic(expected = "gemm: A has 0 elements, needs 4294967296x4294967296")]
    fn gemm_refuses_shapes_whose_element_counts_overflow() {
        // m·k, k·n and m·n are all 2^64: wrapped, each would be 0 and pass the length checks.
        let big = 1usize << 32;
        gemm(big, big, big, 1.0, &[], true, &[], true, 0.0, &mut []);
    }

    #[test]
    fn gemm_packed_matches_gemm_for_every_shape_and_beta() {
        let mut rnd = uniform_stream(1u32);
        for &(m, k, n) in
            &[(1, 1, 1), (3, 5, 17), (4, 16, 16), (7, 33, 40), (12, 128, 384), (5, 9, 3)]
        {
            for tb in [false, true] {
                for beta in [0.0f32, 1.0, 0.5] {
                    let a: Vec<f32> = (0..m * k).map(|_| rnd()).collect();
                    let b: Vec<f32> = (0..k * n).map(|_| rnd()).collect();
                    let c0: Vec<f32> = (0..m * n).map(|_| rnd()).collect();
                    let mut want = c0.clone();
                    gemm(m, k, n, 1.0, &a, false, &b, tb, beta, &mut want);
                    let mut got = c0.clone();
                    gemm_packed(m, &a, &PackedB::new(k, n, &b, tb), beta, &mut got);
                    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                        assert!(
                            (g - w).abs() < 1e-5,
                            "m{m} k{k} n{n} tb{tb} beta{beta} [{i}]: {g} vs {w}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn gemm_packed_is_bitwise_one_fma_chain_per_element() {
        // Every element must equal the sequential fused multiply-add chain from +0, whichever
        // micro-kernel (AVX2 registers or the portable loop) ran and for every row remainder.
        let mut rnd = uniform_stream(7u32);
        for &(m, k, n) in &[(1, 1, 1), (2, 7, 33), (3, 64, 32), (4, 129, 65), (8, 128, 384)] {
            let a: Vec<f32> = (0..m * k).map(|_| rnd()).collect();
            let b: Vec<f32> = (0..k * n).map(|_| rnd()).collect();
            let mut got = vec![f32::NAN; m * n];
            gemm_packed(m, &a, &PackedB::new(k, n, &b, false), 0.0, &mut got);
            for i in 0..m {
                for j in 0..n {
                    let want =
                        (0..k).fold(0.0f32, |acc, p| a[i * k + p].mul_add(b[p * n + j], acc));
                    assert_eq!(
                        got[i * n + j].to_bits(),
                        want.to_bits(),
                        "m{m} k{k} n{n} [{i},{j}]"
                    );
                }
            }
        }
    }

    #[test]
    fn packed_micro_kernels_agree_bitwise() {
        let (k, r) = (77, 3);
        let a: Vec<f32> = (0..r * k).map(|i| ((i * 7919) % 211) as f32 / 97.0 - 1.0).collect();
        let panel: Vec<f32> =
            (0..k * NR).map(|i| ((i * 104_729) % 193) as f32 / 89.0 - 1.0).collect();
        let portable = packed_dots_portable::<3>(&a, &panel);
        assert_eq!(packed_dots::<3>(&a, &panel), portable);
        #[cfg(target_arch = "x86_64")]
        if level() >= 1 {
            // SAFETY: AVX2 and FMA are present; `a` holds 3·k and `panel` k·NR values.
            let simd = unsafe { packed_dots_avx2::<3>(a.as_ptr(), panel.as_ptr(), k) };
            let bits =
                |x: &[[f32; NR]; 3]| x.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&simd), bits(&portable));
        }
    }

    #[test]
    fn repacking_a_used_buffer_equals_a_fresh_packing() {
        // A reused buffer holds old values everywhere; the padding of the last panel must
        // still come out zero, for both storage orders.
        let b: Vec<f32> = (0..200 * 70).map(|i| (i % 13) as f32 - 6.0).collect();
        for tb in [false, true] {
            let mut reused = PackedB::new(200, 70, &b, tb);
            reused.data.iter_mut().for_each(|v| *v = f32::NAN);
            for &(k, n) in &[(5, 40), (200, 70), (3, 1)] {
                reused.pack(k, n, &b, tb);
                let fresh = PackedB::new(k, n, &b, tb);
                assert_eq!(reused.dims(), fresh.dims());
                assert_eq!(reused.data.len(), PackedB::packed_len(k, n));
                let same =
                    reused.data.iter().zip(&fresh.data).all(|(x, y)| x.to_bits() == y.to_bits());
                assert!(same, "k{k} n{n} tb{tb}");
                // Padding columns of the last panel are zero.
                let last = &fresh.data[(n.div_ceil(NR) - 1) * k * NR..];
                let w = n - (n.div_ceil(NR) - 1) * NR;
                assert!(last.chunks_exact(NR).all(|row| row[w..].iter().all(|&v| v == 0.0)));
                // Column j of op(B) at depth p.
                let (p, j) = (k - 1, n - 1);
                let want = if tb { b[j * k + p] } else { b[p * n + j] };
                assert_eq!(fresh.data[(j / NR) * k * NR + p * NR + j % NR], want);
            }
        }
    }

    #[test]
    fn gemm_packed_rows_do_not_depend_on_their_batch() {
        // The same row alone and as row 5 of 7 gives bitwise the same output.
        let (k, n) = (37, 21);
        let b: Vec<f32> = (0..k * n).map(|i| ((i * 7919) % 101) as f32 / 50.0 - 1.0).collect();
        let a: Vec<f32> = (0..7 * k).map(|i| ((i * 104_729) % 97) as f32 / 48.0 - 1.0).collect();
        let pb = PackedB::new(k, n, &b, false);
        let mut all = vec![0.0; 7 * n];
        gemm_packed(7, &a, &pb, 0.0, &mut all);
        let mut one = vec![0.0; n];
        gemm_packed(1, &a[5 * k..6 * k], &pb, 0.0, &mut one);
        assert_eq!(&all[5 * n..6 * n], &one[..]);
    }

    #[test]
    fn exp_is_accurate() {
        let mut worst = 0.0f64;
        let mut x = -80.0f32;
        while x < 80.0 {
            let r = (exp_approx(x) as f64 - (x as f64).exp()).abs() / (x as f64).exp();
            worst = worst.max(r);
            x += 0.0137;
        }
        assert!(worst < 5e-7, "exp relative error {worst}");
        assert_eq!(exp_approx(-100.0), 0.0);
        assert_eq!(exp_approx(0.0), 1.0);
    }

    #[test]
    fn tanh_sigmoid_ln_are_accurate() {
        let mut worst = [0.0f64; 3];
        let mut x = -12.0f32;
        while x < 12.0 {
            let xd = x as f64;
            let t = (tanh_approx(x) as f64 - xd.tanh()).abs() / xd.tanh().abs().max(1e-30);
            let s = 1.0 / (1.0 + (-xd).exp());
            let sg = (sigmoid_approx(x) as f64 - s).abs() / s;
            worst[0] = worst[0].max(t);
            worst[1] = worst[1].max(sg);
            let y = xd.abs() + 1e-3;
            let l = (ln_approx(y as f32) as f64 - (y as f32 as f64).ln()).abs()
                / (y as f32 as f64).ln().abs().max(1e-3);
            worst[2] = worst[2].max(l);
            x += 0.00731;
        }
        assert!(worst[0] < 2e-6, "tanh relative error {}", worst[0]);
        assert!(worst[1] < 1e-6, "sigmoid relative error {}", worst[1]);
        assert!(worst[2] < 2e-6, "ln error {}", worst[2]);
        assert_eq!(ln_approx(0.0), f32::NEG_INFINITY);
        assert!(ln_approx(-1.0).is_nan());
        // Subnormal inputs (below 1.18e-38): the exponent of a normal number, not a floor
        // near −88 (the value would disagree with the log's gradient 1/x).
        for x in [1e-38f32, 1e-40, 1e-44, f32::from_bits(1), f32::MIN_POSITIVE] {
            let (got, want) = (ln_approx(x) as f64, (x as f64).ln());
            assert!((got - want).abs() < 2e-6 * want.abs(), "ln({x:e}) = {got} vs {want}");
        }
        let (mut ys, xs) = ([0.0f32; 3], [1e-40f32, 0.5, 3.0]);
        ln_slice(&xs, &mut ys);
        assert!((ys[0] as f64 - (1e-40f64 as f32 as f64).ln()).abs() < 1e-4, "{ys:?}");
    }

    #[test]
    fn slice_kernels_match_scalar() {
        let x: Vec<f32> = (0..100).map(|i| (i as f32 - 50.0) * 0.1).collect();
        let mut y = vec![0.0; 100];
        exp_slice(&x, &mut y);
        for (a, b) in x.iter().zip(&y) {
            assert!((a.exp() - b).abs() <= 1e-6 * a.exp());
        }
        let d = dot(&x, &x);
        let e: f32 = x.iter().map(|v| v * v).sum();
        assert!((d - e).abs() < 1e-3);
    }

    #[test]
    fn blocked_gemm_matches_naive() {
        for &(m, k, n) in &[
            (300, 70, 190),
            (190, 1300, 64),
            (37, 5, 3),
            (1000, 200, 64),
            (12, 64, 192),
            (5, 192, 64),
        ] {
            for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
                let a: Vec<f32> =
                    (0..m * k).map(|i| ((i * 7919) % 13) as f32 * 0.1 - 0.6).collect();
                let b: Vec<f32> =
                    (0..k * n).map(|i| ((i * 104729) % 11) as f32 * 0.1 - 0.5).collect();
                let mut c = vec![1.0f32; m * n];
                gemm(m, k, n, 0.5, &a, ta, &b, tb, 2.0, &mut c);
                for i in (0..m).step_by(7) {
                    for j in (0..n).step_by(5) {
                        let mut s = 0.0f64;
                        for p in 0..k {
                            let av = if ta { a[p * m + i] } else { a[i * k + p] };
                            let bv = if tb { b[j * k + p] } else { b[p * n + j] };
                            s += av as f64 * bv as f64;
                        }
                        let want = 0.5 * s + 2.0;
                        let got = c[i * n + j] as f64;
                        assert!(
                            (got - want).abs() < 1e-3 * (1.0 + want.abs()),
                            "{m}x{k}x{n} ta={ta} tb={tb} ({i},{j}): {got} vs {want}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn gemm_transposes() {
        // A = [[1,2],[3,4]] (2x2), B = [[1,0,1],[0,1,1]] (2x3)
        let a = [1.0, 2.0, 3.0, 4.0];
        let at = [1.0, 3.0, 2.0, 4.0];
        let b = [1.0, 0.0, 1.0, 0.0, 1.0, 1.0];
        let bt = [1.0, 0.0, 0.0, 1.0, 1.0, 1.0];
        let want = [1.0, 2.0, 3.0, 3.0, 4.0, 7.0];
        for (ta, aa) in [(false, &a), (true, &at)] {
            for (tb, bb) in [(false, &b[..]), (true, &bt[..])] {
                let mut c = [f32::NAN; 6];
                gemm(2, 2, 3, 1.0, aa, ta, bb, tb, 0.0, &mut c);
                assert_eq!(c, want, "ta={ta} tb={tb}");
            }
        }
    }

    #[test]
    fn sum_sq_dev_matches_the_two_pass_sum_in_f64() {
        let mut rnd = uniform_stream(7);
        for len in [0usize, 1, 15, 16, 17, 858] {
            let x: Vec<f32> = (0..len).map(|_| 3.0 * rnd()).collect();
            let mu = 0.25f32;
            let want: f64 = x.iter().map(|&v| (f64::from(v) - 0.25).powi(2)).sum();
            let got = f64::from(sum_sq_dev(&x, mu));
            assert!((got - want).abs() <= 1e-5 * (1.0 + want), "len {len}: {got} vs {want}");
        }
    }
}
