//! The 8-bit screening copy of a descriptor matrix ([`QuantRows`]) and the 16-bit code of a
//! query ([`QueryCode`]), and the rigorous bound on the error of their integer dot product.
//!
//! **Codes.** Row `x` (`[dim]` f32) becomes `x~_i = round(x_i / s_x)` in `[-127, 127]` (i8) with
//! `s_x = max_i |x_i| / 127`. A query becomes `q~_i = round(q_i / s_q)` in `[-B, B]` (i16),
//! `s_q = max_i |q_i| / B`, `B = min(32767, (2^31 - 1) / (127 * dim))` (rounded down), so that
//! every partial sum of `x~ . q~` is exact in `i32` (`|x~_i q~_i| <= 127 B`, `dim` terms). The
//! kernels widen row codes to i16 once per tile and multiply with `vpmaddwd`; the query's extra
//! precision makes its own quantisation error negligible, so the screen's window is set by the
//! rows' 8 bits. (An 8-bit query with `vpmaddubsw` runs the kernel alone up to 1.6x faster on
//! the reference Zen 3, but its coarser window doubles the candidates to rerank, and the whole
//! search measured slower: 80-90 against 70 ms of CPU for 1000 queries over 10k rows.)
//!
//! **Bound.** With `x^ = s_x x~`, `q^ = s_q q~`, `e_x = x - x^`, `e_q = q - q^`:
//! `q.x - q^.x^ = q.e_x + e_q.x^`, so by Cauchy-Schwarz
//! `|q.x - s_q s_x (q~.x~)| <= ||q|| ||e_x|| + ||e_q|| ||x^||`. Every norm is computed in f64
//! (`e_x` exactly: `s_x x~_i` has at most 32 significant bits) and rounded up to f32. So the key
//! `||x||^2 - 2 q.x` (the distance less the query's own `||q||^2`) lies in
//! `[key^ - w, key^ + w]`, `key^ = ||x||^2 - 2 s_q s_x (q~.x~)`, `w = 2 (||q|| r_x + ||e_q|| h_x)`,
//! and the screen evaluates those bounds in f32 with a further `slack` of
//! `64 u (||q|| + M)^2 + 2^-100` (`u = 2^-24`, `M` the largest row norm of the row's group of
//! [`GROUP`] rows) that covers every f32 rounding of the evaluation (at most `35 u (||q|| + M)^2`:
//! `||q^|| <= 2 ||q||`, `||x^|| <= 2 ||x||`, five roundings) and, through the absolute term,
//! subnormal underflow. The exact f64 rerank then decides.
//!
//! **Layout.** Rows are packed in groups of [`GROUP`] = 16; group `g` is `chunks` blocks of 32
//! bytes, block `c` holding dims `2c, 2c + 1` of the 16 rows (row `r` at bytes `2r, 2r + 1`).
//! Widened to i16, one block is one AVX-512 register (16 rows, one 32-bit lane each) or two
//! AVX2 registers (rows 0-7, 8-15); dims past `dim` are zero codes. The layout does not depend
//! on the instruction set, so one copy serves every kernel.
//!
//! Rows that cannot be screened (a non-finite value, a norm above [`MAX_NORM`], `dim` above
//! [`MAX_DIM`], more than `u32::MAX` rows) make the copy unusable; the search then scans
//! exactly without it.

use rayon::prelude::*;

/// Rows per group (one AVX-512 register of 32-bit lanes).
pub(crate) const GROUP: usize = 16;
/// Dims per block lane (two i16 products feed one 32-bit lane of `vpmaddwd`).
pub(crate) const LANE_DIMS: usize = 2;
/// Bytes per block: [`GROUP`] rows x [`LANE_DIMS`] dims.
pub(crate) const BLOCK_BYTES: usize = GROUP * LANE_DIMS;
/// Largest row code magnitude.
const ROW_LEVELS: f64 = 127.0;
/// Largest dimension screened (queries then still get 8-bit codes: `(2^31 - 1) / (127 * 65536)`
/// = 258).
pub const MAX_DIM: usize = 65_536;
/// Largest row or query norm screened (so every squared term stays far below `f32::MAX`).
pub const MAX_NORM: f64 = 1e15;
/// `u = 2^-24`, the unit roundoff of f32.
const U32: f32 = f32::EPSILON / 2.0;
/// The f32 rounding allowance of the bound evaluation, in units of `u (||q|| + M)^2`.
const SLACK_UNITS: f32 = 64.0;
/// The absolute allowance for subnormal underflow (`2^-100`).
const SLACK_ABS: f32 = 7.888_609e-31;

/// One block of row codes: 16 rows x 2 dims.
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C, align(32))]
pub(crate) struct Block(pub(crate) [i8; BLOCK_BYTES]);

/// The largest query code magnitude for dimension `dim` (padded to whole lanes).
fn query_levels(dim: usize) -> f64 {
    let d = dim.next_multiple_of(LANE_DIMS).max(1) as u64;
    ((i32::MAX as u64) / (127 * d)).min(i16::MAX as u64) as f64
}

/// Per-row terms of one group, `[GROUP]` each. Rows past the end of the matrix are never
/// reported (`valid` counts the real ones).
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C, align(64))]
pub(crate) struct GroupMeta {
    /// `||x||^2`, f32.
    pub(crate) norm2: [f32; GROUP],
    /// `s_x`.
    pub(crate) scale: [f32; GROUP],
    /// `r_x >= ||x - x^||`.
    pub(crate) resid: [f32; GROUP],
    /// `h_x >= ||x^||`.
    pub(crate) hat: [f32; GROUP],
    /// `M >= max ||x||` over the group.
    pub(crate) max_norm: f32,
    /// Real rows in the group.
    pub(crate) valid: u32,
    /// Explicit padding to the 64-byte alignment (no implicit padding, so the struct is plain
    /// bytes and can be saved and memory-mapped: [`crate::ivf`]).
    pub(crate) _pad: [u32; 14],
}

const _: () = assert!(std::mem::size_of::<GroupMeta>() == 320);

impl GroupMeta {
    const EMPTY: GroupMeta = GroupMeta {
        norm2: [0.0; GROUP],
        scale: [0.0; GROUP],
        resid: [0.0; GROUP],
        hat: [0.0; GROUP],
        max_norm: 0.0,
        valid: 0,
        _pad: [0; 14],
    };
}

/// A slice of plain values, owned or memory-mapped from a file (the approximate index's
/// saved screening copy, [`crate::ivf`]).
#[derive(Clone)]
pub(crate) enum Store<T: bytemuck::Pod> {
    /// In memory.
    Owned(Vec<T>),
    /// `len` values at byte `offset` of a read-only map (aligned for `T`: checked when the
    /// store is made, [`Store::mapped`]).
    Mapped {
        /// The mapped file.
        map: std::sync::Arc<memmap2::Mmap>,
        /// Byte offset of the first value.
        offset: usize,
        /// Number of values.
        len: usize,
    },
}

impl<T: bytemuck::Pod> Store<T> {
    /// `len` values at byte `offset` of `map`, or why not (out of bounds, misaligned).
    pub(crate) fn mapped(
        map: std::sync::Arc<memmap2::Mmap>,
        offset: usize,
        len: usize,
    ) -> Result<Self, String> {
        let fits = len
            .checked_mul(std::mem::size_of::<T>())
            .and_then(|b| b.checked_add(offset))
            .is_some_and(|end| end <= map.len());
        if !fits {
            return Err(format!(
                "{len} values of {} bytes at byte {offset} run past the end of the file ({} \
                 bytes)",
                std::mem::size_of::<T>(),
                map.len()
            ));
        }
        if !(map.as_ptr() as usize + offset).is_multiple_of(std::mem::align_of::<T>()) {
            return Err(format!(
                "byte {offset} is not aligned to {}",
                std::mem::align_of::<T>()
            ));
        }
        Ok(Store::Mapped { map, offset, len })
    }

    /// The values as an owned vector (copied out of a map once).
    fn make_owned(&mut self) -> &mut Vec<T> {
        if let Store::Mapped { .. } = self {
            *self = Store::Owned(self.to_vec());
        }
        match self {
            Store::Owned(v) => v,
            Store::Mapped { .. } => unreachable!("converted to owned just above"),
        }
    }
}

impl<T: bytemuck::Pod> std::ops::Deref for Store<T> {
    type Target = [T];

    fn deref(&self) -> &[T] {
        match self {
            Store::Owned(v) => v,
            // In bounds and aligned: checked by `Store::mapped`.
            Store::Mapped { map, offset, len } => {
                bytemuck::cast_slice(&map[*offset..*offset + *len * std::mem::size_of::<T>()])
            }
        }
    }
}

/// The screening copy of a `[rows, dim]` matrix: codes, per-row norms and bound terms. Built
/// once with the matrix; it does not hold the f32 rows, which the caller keeps beside it.
#[derive(Clone)]
pub struct QuantRows {
    dim: usize,
    rows: usize,
    chunks: usize,
    codes: Store<Block>,
    meta: Store<GroupMeta>,
    usable: bool,
}

impl std::fmt::Debug for QuantRows {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("QuantRows")
            .field("dim", &self.dim)
            .field("rows", &self.rows)
            .field("usable", &self.usable)
            .finish()
    }
}

/// `v` rounded up to an f32 (`v >= 0`, finite).
fn up(v: f64) -> f32 {
    let f = v as f32;
    if (f as f64) < v { f.next_up() } else { f }
}

/// `sqrt(sum)` of a sum of `n` f64 squares, inflated over its rounding and rounded up to f32.
fn norm_up(sum_sq: f64, n: usize) -> f32 {
    up((sum_sq * (1.0 + (n as f64 + 4.0) * f64::EPSILON)).sqrt())
}

/// Codes of `v` with `levels`: `(scale, code_i)`; a zero (or underflowing) scale gives zero
/// codes, so `e = v` exactly.
fn codes_of(v: &[f32], levels: f64) -> (f32, impl Iterator<Item = i32> + '_) {
    let amax = v.iter().fold(0f32, |a, &x| a.max(x.abs()));
    let scale = (amax as f64 / levels) as f32;
    let inv = if scale > 0.0 { 1.0 / scale as f64 } else { 0.0 };
    // Round half away from zero by truncation (`round` is a libm call without SSE4.1); any
    // rounding is sound, the residual is computed from the codes actually chosen.
    let it = v.iter().map(move |&x| {
        let t = x as f64 * inv;
        ((t + 0.5f64.copysign(t)) as i32).clamp(-(levels as i32), levels as i32)
    });
    (scale, it)
}

/// The terms of one vector: `(scale, ||v||^2, r >= ||e||, h >= ||v^||)` after writing its codes
/// through `put(i, code)`; `None` if a value is not finite or the norm exceeds [`MAX_NORM`].
fn quantise(
    v: &[f32],
    levels: f64,
    mut put: impl FnMut(usize, i32),
) -> Option<(f32, f64, f32, f32)> {
    if v.iter().any(|x| !x.is_finite()) {
        return None;
    }
    let (scale, codes) = codes_of(v, levels);
    let (mut n2, mut e2, mut c2) = (0f64, 0f64, 0i64);
    for (i, (c, &x)) in codes.zip(v).enumerate() {
        put(i, c);
        let x = x as f64;
        let e = x - scale as f64 * c as f64;
        n2 += x * x;
        e2 += e * e;
        c2 += (c * c) as i64;
    }
    if n2.sqrt() > MAX_NORM {
        return None;
    }
    let hat = norm_up(scale as f64 * scale as f64 * c2 as f64, v.len());
    Some((scale, n2, norm_up(e2, v.len()), hat))
}

impl QuantRows {
    /// The screening copy of `data` (`[rows, dim]`, C order; trailing values that are not a
    /// whole row are ignored).
    pub fn build(data: &[f32], dim: usize) -> Self {
        let mut q = QuantRows::empty(dim);
        q.extend(data);
        q
    }

    fn empty(dim: usize) -> Self {
        QuantRows {
            dim,
            rows: 0,
            chunks: dim.div_ceil(LANE_DIMS),
            codes: Store::Owned(Vec::new()),
            meta: Store::Owned(Vec::new()),
            usable: dim > 0 && dim <= MAX_DIM,
        }
    }

    /// The screening copy of the rows of `data` (`[n, dim]`) taken in `order`: row `i` of the
    /// copy is row `order[i]` of `data` (every `order[i] < n`), so a permuted copy is built
    /// without a permuted f32 matrix (one group of rows gathered at a time).
    pub(crate) fn build_gathered(data: &[f32], dim: usize, order: &[u32]) -> Self {
        let mut q = QuantRows::empty(dim);
        let rows = order.len();
        if rows > u32::MAX as usize || !q.usable {
            q.rows = rows;
            q.usable = false;
            return q;
        }
        let chunks = q.chunks;
        let groups = rows.div_ceil(GROUP);
        let mut codes = vec![Block([0; BLOCK_BYTES]); groups * chunks];
        let mut meta = vec![GroupMeta::EMPTY; groups];
        let ok = codes
            .par_chunks_mut(chunks.max(1))
            .zip(meta.par_iter_mut())
            .zip(order.par_chunks(GROUP))
            .map_init(
                || Vec::with_capacity(GROUP * dim),
                |xs, ((blocks, meta), ids)| {
                    xs.clear();
                    for &i in ids {
                        let i = i as usize;
                        xs.extend_from_slice(&data[i * dim..(i + 1) * dim]);
                    }
                    quantise_group(xs, dim, blocks, meta)
                },
            )
            .reduce(|| true, |a, b| a && b);
        q.codes = Store::Owned(codes);
        q.meta = Store::Owned(meta);
        q.rows = rows;
        q.usable = ok;
        q
    }

    /// A copy from its saved parts (the approximate index's file): checks that the part sizes
    /// are those of `rows` rows of `dim`, and every group's count of real rows.
    pub(crate) fn from_parts(
        dim: usize,
        rows: usize,
        codes: Store<Block>,
        meta: Store<GroupMeta>,
    ) -> Result<Self, String> {
        let mut q = QuantRows::empty(dim);
        if !q.usable || rows > u32::MAX as usize {
            return Err(format!("dimension {dim} or {rows} rows cannot be screened"));
        }
        let groups = rows.div_ceil(GROUP);
        if codes.len() != groups * q.chunks || meta.len() != groups {
            return Err(format!(
                "{} code blocks and {} groups, expected {} and {groups} for {rows} rows of \
                 dimension {dim}",
                codes.len(),
                meta.len(),
                groups * q.chunks
            ));
        }
        for (g, m) in meta.iter().enumerate() {
            let want = (rows - g * GROUP).min(GROUP) as u32;
            if m.valid != want {
                return Err(format!("group {g} holds {} rows, expected {want}", m.valid));
            }
        }
        q.rows = rows;
        q.codes = codes;
        q.meta = meta;
        Ok(q)
    }

    /// The saved parts: code blocks and group terms.
    pub(crate) fn parts(&self) -> (&[Block], &[GroupMeta]) {
        (&self.codes, &self.meta)
    }

    /// Brings the copy up to date with `data`, the whole matrix, whose first `self.rows()` rows
    /// are the ones already quantised (rows were appended): the last partial group and the new
    /// rows are quantised.
    pub fn extend(&mut self, data: &[f32]) {
        let dim = self.dim;
        let rows = data.len().checked_div(dim).unwrap_or(0);
        if rows > u32::MAX as usize {
            self.usable = false;
        }
        if !self.usable {
            self.rows = rows;
            self.codes = Store::Owned(Vec::new());
            self.meta = Store::Owned(Vec::new());
            return;
        }
        let keep = self.rows / GROUP;
        let groups = rows.div_ceil(GROUP);
        let chunks = self.chunks;
        let codes = self.codes.make_owned();
        codes.truncate(keep * chunks);
        codes.resize(groups * chunks, Block([0; BLOCK_BYTES]));
        let meta = self.meta.make_owned();
        meta.truncate(keep);
        meta.resize(groups.max(keep), GroupMeta::EMPTY);
        let ok = codes[keep * chunks..]
            .par_chunks_mut(chunks.max(1))
            .zip(meta[keep..].par_iter_mut())
            .zip(data[keep * GROUP * dim..rows * dim].par_chunks(GROUP * dim))
            .map(|((blocks, meta), xs)| quantise_group(xs, dim, blocks, meta))
            .reduce(|| true, |a, b| a && b);
        self.rows = rows;
        self.usable = ok;
    }

    /// Rows quantised.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// The dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Whether the search can screen with this copy (else it scans exactly without it).
    pub fn usable(&self) -> bool {
        self.usable
    }

    /// Bytes of the copy (codes and per-group bound terms), owned or mapped.
    pub fn bytes(&self) -> usize {
        std::mem::size_of_val::<[Block]>(&self.codes)
            + std::mem::size_of_val::<[GroupMeta]>(&self.meta)
    }

    /// `||x||^2` of row `i` (f32), the norm a search keeps instead of recomputing.
    pub fn norm2(&self, i: usize) -> Option<f32> {
        (self.usable && i < self.rows).then(|| self.meta[i / GROUP].norm2[i % GROUP])
    }

    /// Blocks per group.
    pub(crate) fn chunks(&self) -> usize {
        self.chunks
    }

    /// Groups of rows.
    pub(crate) fn groups(&self) -> usize {
        self.meta.len()
    }

    /// The blocks of group `g`: `[chunks]`.
    pub(crate) fn group_codes(&self, g: usize) -> &[Block] {
        &self.codes[g * self.chunks..(g + 1) * self.chunks]
    }

    /// The bound terms of group `g`.
    pub(crate) fn group_meta(&self, g: usize) -> &GroupMeta {
        &self.meta[g]
    }
}

/// Quantises up to [`GROUP`] rows (`xs`: `[rows, dim]`) into `blocks` and `meta`; false if a row
/// cannot be screened.
fn quantise_group(xs: &[f32], dim: usize, blocks: &mut [Block], meta: &mut GroupMeta) -> bool {
    for b in blocks.iter_mut() {
        b.0 = [0; BLOCK_BYTES];
    }
    *meta = GroupMeta::EMPTY;
    let mut ok = true;
    let mut max_norm = 0f32;
    for (r, x) in xs.chunks_exact(dim).enumerate() {
        let put = |i: usize, c: i32| {
            blocks[i / LANE_DIMS].0[r * LANE_DIMS + i % LANE_DIMS] = c as i8;
        };
        match quantise(x, ROW_LEVELS, put) {
            Some((scale, n2, resid, hat)) => {
                meta.norm2[r] = n2 as f32;
                meta.scale[r] = scale;
                meta.resid[r] = resid;
                meta.hat[r] = hat;
                max_norm = max_norm.max(norm_up(n2, 1));
            }
            None => ok = false,
        }
        meta.valid += 1;
    }
    meta.max_norm = max_norm;
    ok
}

/// A quantised query: codes (`[chunks * 2]`, zero past `dim`) and its bound terms.
#[derive(Clone, Debug)]
pub(crate) struct QueryCode {
    /// `q~`, `[chunks * 2]`.
    pub(crate) codes: Vec<i16>,
    /// `2 s_q`.
    pub(crate) two_scale: f32,
    /// `2 ||q||`, rounded up.
    pub(crate) two_norm: f32,
    /// `2 ||e_q||`, rounded up.
    pub(crate) two_resid: f32,
    /// `||q||`, rounded up.
    pub(crate) norm: f32,
    /// Whether the query can be screened (finite, norm at most [`MAX_NORM`]).
    pub(crate) usable: bool,
}

impl QueryCode {
    /// The code of `q` (`[dim]`) for rows of `chunks` blocks.
    pub(crate) fn new(q: &[f32], chunks: usize) -> Self {
        let mut codes = vec![0i16; chunks * LANE_DIMS];
        let terms = quantise(q, query_levels(q.len()), |i, c| codes[i] = c as i16);
        match terms {
            Some((scale, n2, resid, _)) => QueryCode {
                codes,
                two_scale: 2.0 * scale,
                two_norm: 2.0 * norm_up(n2, 1),
                two_resid: 2.0 * resid,
                norm: norm_up(n2, 1),
                usable: true,
            },
            None => QueryCode {
                codes,
                two_scale: 0.0,
                two_norm: 0.0,
                two_resid: 0.0,
                norm: 0.0,
                usable: false,
            },
        }
    }

    /// The f32 rounding allowance against a group whose largest row norm is `max_norm`.
    #[inline(always)]
    pub(crate) fn slack(&self, max_norm: f32) -> f32 {
        let s = self.norm + max_norm;
        SLACK_UNITS * U32 * (s * s) + SLACK_ABS
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bound holds for every pair, and rows decode to within it.
    #[test]
    fn dot_error_is_within_the_bound() {
        let dim = 37;
        let mut r = ndt_testkit::Lcg::from_state(1);
        let mut next = || (r.unit_f32() - 0.5) * 4.0;
        let rows: Vec<f32> = (0..40 * dim)
            .map(|i| next() * if i % 7 == 0 { 1e3 } else { 1.0 })
            .collect();
        let q = QuantRows::build(&rows, dim);
        assert!(q.usable());
        for _ in 0..20 {
            let qv: Vec<f32> = (0..dim).map(|_| next()).collect();
            let qc = QueryCode::new(&qv, q.chunks());
            for (j, x) in rows.chunks_exact(dim).enumerate() {
                let (g, r) = (j / GROUP, j % GROUP);
                let meta = q.group_meta(g);
                let mut dot = 0i64;
                for (i, &qi) in qc.codes.iter().enumerate() {
                    let b = q.group_codes(g)[i / LANE_DIMS].0[r * LANE_DIMS + i % LANE_DIMS];
                    dot += b as i64 * qi as i64;
                }
                let approx = (qc.two_scale as f64 / 2.0) * meta.scale[r] as f64 * dot as f64;
                let exact: f64 = qv.iter().zip(x).map(|(&a, &b)| a as f64 * b as f64).sum();
                let w = (qc.two_norm as f64 * meta.resid[r] as f64
                    + qc.two_resid as f64 * meta.hat[r] as f64)
                    / 2.0;
                assert!(
                    (exact - approx).abs() <= w,
                    "row {j}: {exact} vs {approx} +- {w}"
                );
            }
        }
    }

    /// A gathered copy equals the copy of the permuted matrix, code for code and term for
    /// term, and its saved parts rebuild it (`from_parts` checks the group counts).
    #[test]
    fn gathered_copy_equals_the_copy_of_the_permuted_rows() {
        let dim = 19;
        let mut r = ndt_testkit::Lcg::from_state(3);
        let rows: Vec<f32> = (0..37 * dim).map(|_| r.unit_f32() - 0.5).collect();
        let order: Vec<u32> = (0..37u32).map(|i| (i * 11) % 37).collect();
        let permuted: Vec<f32> = order
            .iter()
            .flat_map(|&i| {
                rows[i as usize * dim..(i as usize + 1) * dim]
                    .iter()
                    .copied()
            })
            .collect();
        let want = QuantRows::build(&permuted, dim);
        let got = QuantRows::build_gathered(&rows, dim, &order);
        assert_eq!((got.rows(), got.usable()), (37, true));
        // 3 groups of 16 rows: 10 blocks of 32 bytes (dims 0..20) and 320 bytes of terms each.
        assert_eq!(got.bytes(), 3 * (10 * 32 + 320));
        let bytes = |q: &QuantRows| {
            let (c, m) = q.parts();
            (
                bytemuck::cast_slice::<Block, u8>(c).to_vec(),
                bytemuck::cast_slice::<GroupMeta, u8>(m).to_vec(),
            )
        };
        assert_eq!(bytes(&got), bytes(&want));
        let (c, m) = got.parts();
        let back =
            QuantRows::from_parts(dim, 37, Store::Owned(c.to_vec()), Store::Owned(m.to_vec()))
                .expect("parts");
        assert_eq!(bytes(&back), bytes(&want));
        assert!(
            QuantRows::from_parts(dim, 36, Store::Owned(c.to_vec()), Store::Owned(m.to_vec()))
                .is_err()
        );
    }

    #[test]
    fn unscreenable_rows_make_the_copy_unusable() {
        assert!(!QuantRows::build(&[1.0, f32::NAN], 2).usable());
        assert!(!QuantRows::build(&[1e30, 0.0], 2).usable());
        assert!(QuantRows::build(&[0.0, 0.0, 1e-40, -1e-45], 2).usable());
        assert!(!QuantRows::build(&[], 0).usable());
    }
}
