//! The file of an [`IvfIndex`]: `approximate.ivf` in the database directory.
//!
//! Layout (little-endian):
//! - bytes 0..8: the magic `NDT-IVF\n`; bytes 8..16: `u64` length `h` of the header;
//! - bytes 16..16 + h: the header, JSON: `{"format": "ndt-ivf", "version": 1, "dim", "rows",
//!   "lists", "config": IvfConfig, "fingerprint": "16 hex digits", "sections": {name: [byte
//!   offset, byte length]}}`;
//! - the sections, each at a multiple of 64 bytes: `centroids` (`f32 [lists, dim]`), `offsets`
//!   (`u64 [lists + 1]`), `ids` (`u32 [rows]`), `codes` (the screening copy's 32-byte blocks) and
//!   `meta` (its 320-byte group terms).
//!
//! Written atomically (temp file, then rename) and streamed, so a 10M-row index is never held
//! twice. Opening maps the file and checks everything a search relies on for memory safety and
//! for meaning: the magic, the header, every section's size and alignment, the offsets (from 0,
//! non-decreasing, ending at `rows`), `ids` (a permutation of the rows), finite centroids, each
//! group's row count, and the fingerprint of the database's descriptors (a stale index is
//! refused). Any failure is an error naming the file.

use std::io::Write;
use std::path::Path;
use std::sync::Arc;

use crate::quant::{Block, GroupMeta, QuantRows, Store};
use crate::{IndexError, IvfConfig, IvfIndex};

/// The file name of the approximate index inside a database directory.
pub const IVF_FILE: &str = "approximate.ivf";

const MAGIC: &[u8; 8] = b"NDT-IVF\n";
const FORMAT: &str = "ndt-ivf";
const VERSION: u32 = 1;
/// Section alignment in the file.
const ALIGN: usize = 64;
/// The largest header read.
const MAX_HEADER_BYTES: u64 = 1 << 20;

#[derive(serde::Serialize, serde::Deserialize)]
struct Header {
    format: String,
    version: u32,
    dim: usize,
    rows: usize,
    lists: usize,
    config: IvfConfig,
    fingerprint: String,
    sections: Sections,
}

#[derive(serde::Serialize, serde::Deserialize, Clone, Copy)]
struct Sections {
    centroids: [usize; 2],
    offsets: [usize; 2],
    ids: [usize; 2],
    codes: [usize; 2],
    meta: [usize; 2],
}

fn format_err(path: &Path, message: impl Into<String>) -> IndexError {
    IndexError::Format {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

impl IvfIndex {
    /// Saves the index to `path` (atomically).
    pub fn save(&self, path: &Path) -> Result<(), IndexError> {
        let (codes, meta) = self.quant.parts();
        let lens = [
            self.centroids.len() * 4,
            self.offsets.len() * 8,
            self.ids.len() * 4,
            std::mem::size_of_val(codes),
            std::mem::size_of_val(meta),
        ];
        // The header's length depends on the offsets it lists: lay out with a header size
        // bound, then pad the real header up to it.
        let mut header = Header {
            format: FORMAT.into(),
            version: VERSION,
            dim: self.dim,
            rows: self.rows,
            lists: self.lists(),
            config: self.config.clone(),
            fingerprint: format!("{:016x}", self.fingerprint),
            sections: Sections {
                centroids: [0; 2],
                offsets: [0; 2],
                ids: [0; 2],
                codes: [0; 2],
                meta: [0; 2],
            },
        };
        let probe = serde_json::to_vec(&header).map_err(|e| format_err(path, e.to_string()))?;
        // Each offset grows by at most 20 digits from the 1-digit zeros.
        let header_room = probe.len() + 10 * 20;
        let mut at = (16 + header_room).next_multiple_of(ALIGN);
        let mut place = |len: usize| {
            let s = [at, len];
            at = (at + len).next_multiple_of(ALIGN);
            s
        };
        header.sections = Sections {
            centroids: place(lens[0]),
            offsets: place(lens[1]),
            ids: place(lens[2]),
            codes: place(lens[3]),
            meta: place(lens[4]),
        };
        let mut json = serde_json::to_vec(&header).map_err(|e| format_err(path, e.to_string()))?;
        debug_assert!(json.len() <= header_room);
        json.resize(header_room, b' ');
        let s = header.sections;
        let parts: [(&[u8], [usize; 2]); 5] = [
            (bytemuck::cast_slice(&self.centroids), s.centroids),
            (bytemuck::cast_slice(&self.offsets), s.offsets),
            (bytemuck::cast_slice(&self.ids[..]), s.ids),
            (bytemuck::cast_slice(codes), s.codes),
            (bytemuck::cast_slice(meta), s.meta),
        ];
        ndt_fs::write_with(path, |w: &mut dyn Write| {
            w.write_all(MAGIC)?;
            w.write_all(&(header_room as u64).to_le_bytes())?;
            w.write_all(&json)?;
            let mut pos = 16 + header_room;
            for (bytes, [offset, _]) in parts {
                w.write_all(&vec![0u8; offset - pos])?;
                // Large sections in pieces, so the writer's buffer is not the bottleneck.
                for piece in bytes.chunks(1 << 24) {
                    w.write_all(piece)?;
                }
                pos = offset + bytes.len();
            }
            Ok(())
        })?;
        Ok(())
    }

    /// Opens the index saved at `path` (memory-mapped) for the database rows `rows`, checking
    /// the file (see the module docs) and that it was built from exactly these rows.
    pub fn open(path: &Path, rows: &crate::Descriptors) -> Result<Self, IndexError> {
        let index = Self::open_unchecked(path)?;
        index.check_rows(rows, &path.display().to_string())?;
        Ok(index)
    }

    /// [`IvfIndex::open`] without the database check (for inspecting a file).
    pub fn open_unchecked(path: &Path) -> Result<Self, IndexError> {
        let io = |source| IndexError::Io {
            path: path.to_path_buf(),
            source,
        };
        let file = std::fs::File::open(path).map_err(io)?;
        // SAFETY: the map is read-only; like every map of a file, it assumes the file is not
        // truncated while mapped (the index files are written by rename, never in place).
        let map = Arc::new(unsafe { memmap2::Mmap::map(&file) }.map_err(io)?);
        let bad = |m: String| format_err(path, m);
        if map.len() < 16 || &map[..8] != MAGIC {
            return Err(bad(format!(
                "not an approximate index (no {:?} magic)",
                String::from_utf8_lossy(MAGIC).trim()
            )));
        }
        let h = u64::from_le_bytes(map[8..16].try_into().expect("8 bytes"));
        if h > MAX_HEADER_BYTES || 16 + h as usize > map.len() {
            return Err(bad(format!(
                "header of {h} bytes: larger than {MAX_HEADER_BYTES} or than the file"
            )));
        }
        let header: Header = serde_json::from_slice(&map[16..16 + h as usize])
            .map_err(|e| bad(format!("header: {e}")))?;
        if header.format != FORMAT || header.version != VERSION {
            return Err(bad(format!(
                "format {:?} version {}, expected {FORMAT:?} version {VERSION}",
                header.format, header.version
            )));
        }
        let (dim, rows, lists) = (header.dim, header.rows, header.lists);
        if dim == 0 || rows == 0 || lists == 0 || lists > rows || rows > u32::MAX as usize {
            return Err(bad(format!(
                "dim {dim}, {rows} rows, {lists} lists: not a valid index shape"
            )));
        }
        let fingerprint = u64::from_str_radix(&header.fingerprint, 16)
            .map_err(|e| bad(format!("fingerprint {:?}: {e}", header.fingerprint)))?;
        let s = header.sections;
        let section = |name: &str, [offset, len]: [usize; 2], item: usize, want: usize| {
            if len != want.saturating_mul(item) {
                return Err(bad(format!(
                    "section {name}: {len} bytes, expected {want} values of {item} bytes"
                )));
            }
            Ok((offset, want))
        };
        let chunks = dim.div_ceil(crate::quant::LANE_DIMS);
        let groups = rows.div_ceil(crate::quant::GROUP);
        let (c_off, c_len) = section("centroids", s.centroids, 4, lists.saturating_mul(dim))?;
        let (o_off, o_len) = section("offsets", s.offsets, 8, lists + 1)?;
        let (i_off, i_len) = section("ids", s.ids, 4, rows)?;
        let (k_off, k_len) = section(
            "codes",
            s.codes,
            std::mem::size_of::<Block>(),
            groups.saturating_mul(chunks),
        )?;
        let (m_off, m_len) = section("meta", s.meta, std::mem::size_of::<GroupMeta>(), groups)?;
        let map_err = |name: &'static str| move |e: String| bad(format!("section {name}: {e}"));
        let centroids: Store<f32> =
            Store::mapped(map.clone(), c_off, c_len).map_err(map_err("centroids"))?;
        let centroids = centroids.to_vec();
        if let Some(i) = centroids.iter().position(|x| !x.is_finite()) {
            return Err(bad(format!(
                "centroid {} holds a non-finite value",
                i / dim
            )));
        }
        let offsets: Store<u64> =
            Store::mapped(map.clone(), o_off, o_len).map_err(map_err("offsets"))?;
        let offsets = offsets.to_vec();
        if offsets[0] != 0
            || offsets[lists] != rows as u64
            || offsets.windows(2).any(|w| w[0] > w[1])
        {
            return Err(bad(format!(
                "list offsets must rise from 0 to the {rows} rows"
            )));
        }
        let ids: Store<u32> = Store::mapped(map.clone(), i_off, i_len).map_err(map_err("ids"))?;
        let mut seen = vec![false; rows];
        for &i in ids.iter() {
            match seen.get_mut(i as usize) {
                Some(s) if !*s => *s = true,
                _ => {
                    return Err(bad(format!(
                        "ids are not a permutation of the {rows} rows (row {i})"
                    )));
                }
            }
        }
        drop(seen);
        let codes: Store<Block> =
            Store::mapped(map.clone(), k_off, k_len).map_err(map_err("codes"))?;
        let meta: Store<GroupMeta> =
            Store::mapped(map.clone(), m_off, m_len).map_err(map_err("meta"))?;
        let quant = QuantRows::from_parts(dim, rows, codes, meta).map_err(bad)?;
        let centroid_norms = super::kmeans::norms(&centroids, dim);
        Ok(IvfIndex {
            dim,
            rows,
            config: header.config,
            centroids,
            centroid_norms,
            offsets,
            ids,
            quant,
            fingerprint,
        })
    }
}
