//! Seeded mutation of valid inputs: generic byte edits (bit flips, byte sets, insertions,
//! deletions, duplicated ranges, splices of two seeds, truncation) and structure-aware edits
//! chosen by the input's [`Structure`]: numbers and tokens of text (header fields such as
//! `POINTS`, npy shape and dtype strings, JSON offsets, CSV cells, TOML values) replaced by
//! huge, negative, non-finite or empty values; little-endian integer and float fields of binary
//! headers; pickle opcodes (memo references, lengths, containers); the entries of a zip
//! archive, mutated one at a time and re-zipped. Every choice comes from the caller's generator,
//! so a run is a pure function of its seed.

use rand::Rng;
use rand::seq::IndexedRandom;
use rand_chacha::ChaCha8Rng;

/// How an input is built, which selects the structure-aware edits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Structure {
    /// Text throughout (CSV, JSON, TOML, ASCII PCD / PLY).
    Text,
    /// A text header, then binary data (binary PCD / PLY, npy, safetensors, `.ndt`).
    TextHeader,
    /// Binary records with fixed fields (LAS, `.bin` clouds and cells).
    Binary,
    /// A Python pickle.
    Pickle,
    /// A zip archive (`.pth.tar`) whose entries are a pickle and binary records.
    Zip,
}

/// Textual values that break parsers: huge, negative, non-finite, empty, overflowing.
const TEXT_NUMBERS: &[&[u8]] = &[
    b"0",
    b"1",
    b"-1",
    b"2",
    b"-0",
    b"",
    b"NaN",
    b"nan",
    b"inf",
    b"-inf",
    b"1e309",
    b"-1e309",
    b"1e30",
    b"1e-320",
    b"0.5",
    b"255",
    b"256",
    b"65536",
    b"2147483647",
    b"2147483648",
    b"4294967295",
    b"4294967296",
    b"9223372036854775807",
    b"9223372036854775808",
    b"18446744073709551615",
    b"18446744073709551616",
    b"-9223372036854775808",
    b"99999999999999999999999999",
    b"1000000000",
];

/// Interesting integer values for binary fields (as u64; narrowed to the field width).
const INTS: &[u64] = &[
    0,
    1,
    2,
    3,
    7,
    8,
    0x7f,
    0x80,
    0xff,
    0x100,
    0x7fff,
    0x8000,
    0xffff,
    0x1_0000,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_ffff,
    0x1_0000_0000,
    0x7fff_ffff_ffff_ffff,
    0x8000_0000_0000_0000,
    u64::MAX,
    u64::MAX - 1,
];

/// Pickle opcode snippets: memo puts and gets, containers, marks, huge lengths, stops.
const PICKLE_SNIPPETS: &[&[u8]] = &[
    b"h\x00",
    b"h\x01",
    b"j\x00\x00\x00\x00",
    b"j\xff\xff\xff\xff",
    b"q\x00",
    b"q\x01",
    b"r\x00\x00\x00\x00",
    b"\x94",
    b"]",
    b")",
    b"}",
    b"(",
    b"e",
    b"a",
    b"t",
    b"l",
    b"d",
    b"s",
    b"u",
    b"0",
    b"1",
    b"2",
    b"N",
    b".",
    b"\x85",
    b"\x86",
    b"\x87",
    b"\x88",
    b"R",
    b"b",
    b"\x81",
    b"\x93",
    b"Q",
    b"K\xff",
    b"M\xff\xff",
    b"J\xff\xff\xff\x7f",
    b"\x8a\x08\xff\xff\xff\xff\xff\xff\xff\x7f",
    b"\x8a\xff",
    b"\x8b\xff\xff\xff\x7f",
    b"\x8c\x01a",
    b"\x8c\xff",
    b"X\xff\xff\xff\xff",
    b"X\x00\x00\x00\x00",
    b"B\xff\xff\xff\x7f",
    b"\x8d\xff\xff\xff\xff\xff\xff\xff\xff",
    b"\x8e\xff\xff\xff\xff\xff\xff\xff\x7f",
    b"\x95\xff\xff\xff\xff\xff\xff\xff\xff",
    b"G\x7f\xf8\x00\x00\x00\x00\x00\x00",
    b"cnumpy\ndtype\n",
    b"ctorch._utils\n_rebuild_tensor_v2\n",
    b"\x80\x05",
    b"\x80\x06",
    // Two references to the previous memo entry in a new list: doubles per repetition.
    b"](h\x00h\x00e\x94",
];

/// The most bytes a mutated input may have (relative to the largest seed).
pub fn size_limit(largest_seed: usize) -> usize {
    (largest_seed * 4).max(64 << 10)
}

/// One mutated copy of `seeds[pick]` with one to four stacked edits; `tokens` are the
/// format's own words (keywords, dtype strings, field names).
pub fn mutate(
    rng: &mut ChaCha8Rng,
    seeds: &[Vec<u8>],
    structure: Structure,
    tokens: &[&[u8]],
) -> Vec<u8> {
    let Some(base) = seeds.choose(rng) else {
        return Vec::new();
    };
    let limit = size_limit(seeds.iter().map(Vec::len).max().unwrap_or(0));
    let mut data = base.clone();
    let edits = rng.random_range(1..=4);
    for _ in 0..edits {
        edit(rng, &mut data, seeds, structure, tokens);
        if data.len() > limit {
            data.truncate(limit);
        }
    }
    data
}

/// One edit of `data`, in place.
fn edit(
    rng: &mut ChaCha8Rng,
    data: &mut Vec<u8>,
    seeds: &[Vec<u8>],
    structure: Structure,
    tokens: &[&[u8]],
) {
    // Half the edits are structure-aware.
    if rng.random_bool(0.5) {
        match structure {
            Structure::Text => text_edit(rng, data, tokens),
            Structure::TextHeader => {
                let header = text_header_len(data);
                if rng.random_bool(0.6) && header > 0 {
                    let mut head = data[..header].to_vec();
                    text_edit(rng, &mut head, tokens);
                    data.splice(..header, head);
                } else {
                    binary_field(rng, data, header);
                }
            }
            Structure::Binary => binary_field(rng, data, 0),
            Structure::Pickle => pickle_edit(rng, data),
            Structure::Zip => zip_edit(rng, data, tokens),
        }
        return;
    }
    byte_edit(rng, data, seeds);
}

/// A random position in `0..=len`.
fn pos(rng: &mut ChaCha8Rng, len: usize) -> usize {
    rng.random_range(0..=len)
}

/// Generic byte edits.
fn byte_edit(rng: &mut ChaCha8Rng, data: &mut Vec<u8>, seeds: &[Vec<u8>]) {
    let len = data.len();
    match rng.random_range(0..8) {
        0 if len > 0 => {
            let i = rng.random_range(0..len);
            data[i] ^= 1 << rng.random_range(0..8);
        }
        1 if len > 0 => {
            let i = rng.random_range(0..len);
            data[i] = *[0u8, 0xff, 0x7f, 0x80, b'\n', b' ', rng.random()]
                .choose(rng)
                .unwrap_or(&0);
        }
        2 => {
            let n = rng.random_range(1..=16);
            let at = pos(rng, len);
            let bytes: Vec<u8> = (0..n).map(|_| rng.random()).collect();
            data.splice(at..at, bytes);
        }
        3 if len > 0 => {
            let at = rng.random_range(0..len);
            let n = rng.random_range(1..=(len - at).min(64));
            data.drain(at..at + n);
        }
        4 if len > 0 => {
            // Duplicate a range (repeats records, header lines, opcodes).
            let at = rng.random_range(0..len);
            let n = rng.random_range(1..=(len - at).min(256));
            let chunk = data[at..at + n].to_vec();
            let to = pos(rng, len);
            data.splice(to..to, chunk);
        }
        5 => {
            // Splice: a prefix of this input and a suffix of another seed.
            if let Some(other) = seeds.choose(rng) {
                let cut = pos(rng, len);
                let from = pos(rng, other.len());
                data.truncate(cut);
                data.extend_from_slice(&other[from..]);
            }
        }
        6 => {
            let keep = pos(rng, len);
            data.truncate(keep);
        }
        _ => binary_field(rng, data, 0),
    }
}

/// Writes an interesting integer (1, 2, 4 or 8 bytes, little-endian) or float at a random
/// offset, half the time within the first 256 bytes (where the headers are) or from `from`.
fn binary_field(rng: &mut ChaCha8Rng, data: &mut [u8], from: usize) {
    let len = data.len();
    if len == 0 {
        return;
    }
    let width = *[1usize, 2, 4, 8].choose(rng).unwrap_or(&4);
    if width > len {
        return;
    }
    let start = if from < len && rng.random_bool(0.5) {
        from
    } else {
        0
    };
    let end = if rng.random_bool(0.5) {
        (start + 256).min(len)
    } else {
        len
    };
    if end < start + width {
        return;
    }
    let mut at = rng.random_range(start..=end - width);
    if rng.random_bool(0.7) {
        at -= (at - start) % width; // aligned, as record fields are
    }
    let bytes: [u8; 8] = if rng.random_bool(0.25) {
        // Floats: non-finite, huge, tiny, negative zero.
        if width == 8 {
            let v = *[
                f64::NAN,
                f64::INFINITY,
                f64::NEG_INFINITY,
                1e308,
                -1e308,
                -0.0,
                5e-324,
            ]
            .choose(rng)
            .unwrap_or(&f64::NAN);
            v.to_le_bytes()
        } else {
            let v = *[f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 3e38, -0.0]
                .choose(rng)
                .unwrap_or(&f32::NAN);
            let mut b = [0u8; 8];
            b[..4].copy_from_slice(&v.to_le_bytes());
            b
        }
    } else {
        let v = match rng.random_range(0..4) {
            0 => rng.random(),
            1 => len as u64 + rng.random_range(0..3),
            _ => *INTS.choose(rng).unwrap_or(&0),
        };
        v.to_le_bytes()
    };
    let w = width.min(if rng.random_bool(0.25) { 4 } else { 8 });
    data[at..at + w].copy_from_slice(&bytes[..w]);
}

/// The length of a text header: up to and including the line `DATA ...` (PCD) or
/// `end_header` (PLY); npy's and safetensors' length-prefixed headers; `.ndt`'s JSON header;
/// else the first 256 bytes or the whole input.
fn text_header_len(data: &[u8]) -> usize {
    if data.starts_with(b"\x93NUMPY") && data.len() >= 10 {
        return (10 + u16::from_le_bytes([data[8], data[9]]) as usize).min(data.len());
    }
    if data.len() >= 8 && data.get(8) == Some(&b'{') {
        let n = u64::from_le_bytes(data[..8].try_into().unwrap_or([0; 8]));
        return (8 + n.min(data.len() as u64) as usize).min(data.len());
    }
    // Text headers are short: look in the first 4 KiB only.
    let probe = &data[..data.len().min(4096)];
    let after_line = |key: &[u8]| {
        find(probe, key).map(|i| {
            data[i..]
                .iter()
                .position(|&b| b == b'\n')
                .map_or(data.len(), |j| i + j + 1)
        })
    };
    if let Some(end) = after_line(b"\nDATA ").or_else(|| after_line(b"end_header")) {
        return end;
    }
    // `.ndt`: the JSON header ends at the last `}` of the first 4 KiB.
    probe
        .iter()
        .rposition(|&b| b == b'}')
        .map_or(data.len().min(256), |i| i + 1)
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

/// Structure-aware edits of text: numbers, tokens, lines, CSV cells.
fn text_edit(rng: &mut ChaCha8Rng, data: &mut Vec<u8>, tokens: &[&[u8]]) {
    match rng.random_range(0..7) {
        0..=2 => replace_number(rng, data),
        3 => {
            // Replace a word by a token of the format (or insert one).
            let token = tokens.choose(rng).copied().unwrap_or(b"x");
            match pick_span(rng, data, |b| b.is_ascii_alphanumeric() || b == b'_') {
                Some((s, e)) if rng.random_bool(0.7) => {
                    data.splice(s..e, token.iter().copied());
                }
                _ => {
                    let at = pos(rng, data.len());
                    data.splice(at..at, token.iter().copied());
                }
            }
        }
        4 => line_edit(rng, data),
        5 => cell_edit(rng, data),
        _ => {
            // A UTF-8 BOM, a NUL, CR or invalid UTF-8 somewhere.
            let snippet: &[u8] = [
                &b"\xEF\xBB\xBF"[..],
                b"\0",
                b"\r",
                b"\xff\xfe",
                b"\"",
                b"\\",
            ]
            .choose(rng)
            .copied()
            .unwrap_or(b"\0");
            let at = if rng.random_bool(0.3) {
                0
            } else {
                pos(rng, data.len())
            };
            data.splice(at..at, snippet.iter().copied());
        }
    }
}

/// A random maximal span of bytes matching `class`.
fn pick_span(
    rng: &mut ChaCha8Rng,
    data: &[u8],
    class: impl Fn(u8) -> bool,
) -> Option<(usize, usize)> {
    let mut spans = Vec::new();
    let mut i = 0;
    while i < data.len() {
        if class(data[i]) {
            let s = i;
            while i < data.len() && class(data[i]) {
                i += 1;
            }
            spans.push((s, i));
        } else {
            i += 1;
        }
    }
    spans.choose(rng).copied()
}

/// Replaces a number (digits with sign, point and exponent) by an interesting one, or by its
/// double, its successor or its predecessor.
fn replace_number(rng: &mut ChaCha8Rng, data: &mut Vec<u8>) {
    let Some((s, e)) = pick_span(rng, data, |b| {
        b.is_ascii_digit() || b == b'-' || b == b'.' || b == b'e' || b == b'+'
    }) else {
        return;
    };
    let old = std::str::from_utf8(&data[s..e]).unwrap_or("0");
    let new: Vec<u8> = match (rng.random_range(0..4), old.parse::<i128>()) {
        (0, Ok(v)) => (v.saturating_mul(2)).to_string().into_bytes(),
        (1, Ok(v)) => (v.saturating_add(1)).to_string().into_bytes(),
        (2, Ok(v)) => (v.saturating_sub(1)).to_string().into_bytes(),
        _ => TEXT_NUMBERS.choose(rng).copied().unwrap_or(b"0").to_vec(),
    };
    data.splice(s..e, new);
}

/// Duplicates, deletes or swaps whole lines.
fn line_edit(rng: &mut ChaCha8Rng, data: &mut Vec<u8>) {
    let mut lines: Vec<Vec<u8>> = data.split(|&b| b == b'\n').map(<[u8]>::to_vec).collect();
    if lines.is_empty() {
        return;
    }
    let i = rng.random_range(0..lines.len());
    match rng.random_range(0..3) {
        0 => {
            let copies = *[1usize, 2, 100].choose(rng).unwrap_or(&1);
            for _ in 0..copies {
                lines.insert(i, lines[i].clone());
            }
        }
        1 => {
            lines.remove(i);
        }
        _ => {
            let j = rng.random_range(0..lines.len());
            lines.swap(i, j);
        }
    }
    *data = lines.join(&b'\n');
}

/// CSV-style edits of one line: a cell replaced by an interesting value, a column duplicated
/// or dropped, a quoted cell.
fn cell_edit(rng: &mut ChaCha8Rng, data: &mut Vec<u8>) {
    let mut lines: Vec<Vec<u8>> = data.split(|&b| b == b'\n').map(<[u8]>::to_vec).collect();
    if lines.is_empty() {
        return;
    }
    let i = rng.random_range(0..lines.len().min(8));
    let mut cells: Vec<Vec<u8>> = lines[i].split(|&b| b == b',').map(<[u8]>::to_vec).collect();
    let j = rng.random_range(0..cells.len());
    match rng.random_range(0..4) {
        0 => cells[j] = TEXT_NUMBERS.choose(rng).copied().unwrap_or(b"").to_vec(),
        1 => cells.insert(j, cells[j].clone()),
        2 if cells.len() > 1 => {
            cells.remove(j);
        }
        _ => {
            let mut q = b"\"".to_vec();
            q.extend_from_slice(&cells[j]);
            if rng.random_bool(0.5) {
                q.push(b'"');
            }
            cells[j] = q;
        }
    }
    lines[i] = cells.join(&b',');
    *data = lines.join(&b'\n');
}

/// Pickle edits: an opcode snippet inserted or written over, a length or memo index changed.
fn pickle_edit(rng: &mut ChaCha8Rng, data: &mut Vec<u8>) {
    let snippet = PICKLE_SNIPPETS.choose(rng).copied().unwrap_or(b".");
    // Keep the PROTO header in front most of the time.
    let lo = if data.len() > 2 && rng.random_bool(0.9) {
        2
    } else {
        0
    };
    let at = rng.random_range(lo..=data.len().max(lo));
    let at = at.min(data.len());
    match rng.random_range(0..4) {
        0 | 1 => {
            let copies = if rng.random_bool(0.1) {
                rng.random_range(2..=40)
            } else {
                1
            };
            let mut ins = Vec::new();
            for _ in 0..copies {
                ins.extend_from_slice(snippet);
            }
            data.splice(at..at, ins);
        }
        2 => {
            let end = (at + snippet.len()).min(data.len());
            data.splice(at..end, snippet.iter().copied());
        }
        _ => binary_field(rng, data, lo),
    }
}

/// Zip edits: one entry mutated (a pickle entry as a pickle, the others as binary records)
/// and the archive written again (stored, as `torch.save` does); or the raw archive edited.
fn zip_edit(rng: &mut ChaCha8Rng, data: &mut Vec<u8>, tokens: &[&[u8]]) {
    let Ok(mut entries) = unzip(data) else {
        binary_field(rng, data, 0);
        return;
    };
    if entries.is_empty() || rng.random_bool(0.15) {
        binary_field(rng, data, 0);
        return;
    }
    let i = rng.random_range(0..entries.len());
    let (name, content) = &mut entries[i];
    if name.ends_with(".pkl") {
        pickle_edit(rng, content);
    } else if rng.random_bool(0.2) {
        text_edit(rng, content, tokens);
    } else {
        byte_edit(rng, content, &[]);
    }
    if rng.random_bool(0.05) {
        entries.remove(i);
    }
    if let Ok(bytes) = rezip(&entries) {
        *data = bytes;
    }
}

/// The entries of a zip archive, in archive order.
pub fn unzip(data: &[u8]) -> Result<Vec<(String, Vec<u8>)>, zip::result::ZipError> {
    use std::io::Read;
    let mut zip = zip::ZipArchive::new(std::io::Cursor::new(data))?;
    let mut out = Vec::with_capacity(zip.len());
    for i in 0..zip.len() {
        let mut f = zip.by_index(i)?;
        let mut buf = Vec::new();
        // Seeds are small; a corrupt size stops at 16 MiB.
        f.by_ref().take(16 << 20).read_to_end(&mut buf)?;
        out.push((f.name()?.into_owned(), buf));
    }
    Ok(out)
}

/// A stored zip archive of `entries`.
pub fn rezip(entries: &[(String, Vec<u8>)]) -> Result<Vec<u8>, zip::result::ZipError> {
    use std::io::Write;
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    for (name, content) in entries {
        zip.start_file(name.as_str(), opts)?;
        zip.write_all(content)?;
    }
    Ok(zip.finish()?.into_inner())
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;

    #[test]
    fn mutation_is_a_function_of_the_seed() {
        let seeds = vec![b"WIDTH 3\nPOINTS 3\nDATA ascii\n1 2 3\n".to_vec()];
        let run = |seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            (0..50)
                .map(|_| mutate(&mut rng, &seeds, Structure::TextHeader, &[b"ascii"]))
                .collect::<Vec<_>>()
        };
        assert_eq!(run(7), run(7));
        assert_ne!(run(7), run(8));
    }

    #[test]
    fn zip_entries_survive_a_round_trip() -> Result<(), zip::result::ZipError> {
        let entries = vec![
            ("a/data.pkl".to_string(), b"\x80\x02N.".to_vec()),
            ("a/data/0".to_string(), vec![1, 2, 3]),
        ];
        assert_eq!(unzip(&rezip(&entries)?)?, entries);
        Ok(())
    }
}
