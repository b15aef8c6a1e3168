//! LZF (liblzf), the compression of PCD `DATA binary_compressed`: a byte-oriented LZ77 with
//! control bytes `000LLLLL` (a literal run of `L + 1` bytes) and `LLLooooo oooooooo` (a back
//! reference of length `L + 2`, `L = 7` continued by one more length byte, distance
//! `o + 1` bytes back). Both directions are bounds-checked: corrupt input is an error, never a
//! panic or an over-read.

/// The most output bytes one input byte can give: a 3-byte back reference gives 264.
pub(super) const MAX_EXPANSION: usize = 88;

/// Decompresses `input` into exactly `out_len` bytes; an `out_len` beyond what `input` can give
/// ([`MAX_EXPANSION`] bytes per byte) is refused before anything is allocated.
pub(super) fn decompress(input: &[u8], out_len: usize) -> Result<Vec<u8>, String> {
    if out_len > input.len().saturating_mul(MAX_EXPANSION) {
        return Err(format!(
            "LZF data of {} bytes cannot give the declared {out_len} bytes (at most \
             {MAX_EXPANSION} per byte)",
            input.len()
        ));
    }
    // Capacity from the header, checked above against what the input can expand to.
    let mut out = Vec::with_capacity(out_len);
    let mut ip = 0;
    while ip < input.len() {
        let ctrl = usize::from(input[ip]);
        ip += 1;
        if ctrl < 32 {
            let run = ctrl + 1;
            let lit = input.get(ip..ip + run).ok_or_else(|| {
                format!("LZF literal run of {run} bytes past the end of the input")
            })?;
            if out.len() + run > out_len {
                return Err(format!("LZF output exceeds the declared {out_len} bytes"));
            }
            out.extend_from_slice(lit);
            ip += run;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                len += usize::from(
                    *input
                        .get(ip)
                        .ok_or("LZF input ends inside a back reference")?,
                );
                ip += 1;
            }
            len += 2;
            let low = usize::from(
                *input
                    .get(ip)
                    .ok_or("LZF input ends inside a back reference")?,
            );
            ip += 1;
            let distance = ((ctrl & 0x1f) << 8) + low + 1;
            if distance > out.len() {
                return Err(format!(
                    "LZF back reference {distance} bytes back, only {} decoded",
                    out.len()
                ));
            }
            if out.len() + len > out_len {
                return Err(format!("LZF output exceeds the declared {out_len} bytes"));
            }
            // Byte by byte: the source may overlap the bytes being written (runs).
            let start = out.len() - distance;
            for k in 0..len {
                out.push(out[start + k]);
            }
        }
    }
    if out.len() != out_len {
        return Err(format!(
            "LZF data gives {} bytes, the header declares {out_len}",
            out.len()
        ));
    }
    Ok(out)
}

/// Compresses `input` (greedy matching through a 4096-entry hash of 3-byte prefixes). Any LZF
/// decoder (PCL's included) reads the result.
pub(super) fn compress(input: &[u8]) -> Vec<u8> {
    const MAX_DISTANCE: usize = 1 << 13;
    const MAX_LEN: usize = 264; // 7 + 255 + 2
    let mut out = Vec::with_capacity(input.len() + input.len() / 32 + 1);
    let mut table = vec![usize::MAX; 4096];
    let mut literals: Vec<u8> = Vec::with_capacity(32);
    let flush = |out: &mut Vec<u8>, literals: &mut Vec<u8>| {
        for chunk in literals.chunks(32) {
            out.push((chunk.len() - 1) as u8);
            out.extend_from_slice(chunk);
        }
        literals.clear();
    };
    let mut i = 0;
    while i < input.len() {
        if i + 3 <= input.len() {
            let h = ((usize::from(input[i]) << 16
                | usize::from(input[i + 1]) << 8
                | usize::from(input[i + 2]))
            .wrapping_mul(2_654_435_761)
                >> 20)
                & 4095;
            let candidate = table[h];
            table[h] = i;
            if candidate != usize::MAX
                && i - candidate <= MAX_DISTANCE
                && input[candidate..candidate + 3] == input[i..i + 3]
            {
                let mut len = 3;
                while len < MAX_LEN
                    && i + len < input.len()
                    && input[candidate + len] == input[i + len]
                {
                    len += 1;
                }
                flush(&mut out, &mut literals);
                let (l, distance) = (len - 2, i - candidate - 1);
                if l < 7 {
                    out.push(((l << 5) | (distance >> 8)) as u8);
                } else {
                    out.push(((7 << 5) | (distance >> 8)) as u8);
                    out.push((l - 7) as u8);
                }
                out.push((distance & 0xff) as u8);
                i += len;
                continue;
            }
        }
        literals.push(input[i]);
        i += 1;
    }
    flush(&mut out, &mut literals);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_repetitive_and_random_bytes() -> Result<(), String> {
        let mut state = 12345u32;
        let random: Vec<u8> = (0..5000)
            .map(|_| {
                state = state.wrapping_mul(1_103_515_245).wrapping_add(12345);
                (state >> 16) as u8
            })
            .collect();
        let runs: Vec<u8> = (0..20_000).map(|i| ((i / 300) % 7) as u8).collect();
        let floats: Vec<u8> = (0..3000)
            .flat_map(|i| (f64::from(i % 50) * 0.25).to_le_bytes())
            .collect();
        for data in [Vec::new(), vec![42], random, runs, floats] {
            let packed = compress(&data);
            assert_eq!(decompress(&packed, data.len())?, data);
        }
        Ok(())
    }

    /// A stream written by hand from the format description: literal "abc", then a back
    /// reference of length 5 at distance 3 ("abcab"), then a long one (L = 7 + 3: 12 bytes) at
    /// distance 1 (a run of the last byte).
    #[test]
    fn decodes_a_hand_made_stream() -> Result<(), String> {
        let stream = [2, b'a', b'b', b'c', (3 << 5), 2, (7 << 5), 3, 0];
        assert_eq!(
            decompress(&stream, 3 + 5 + 12)?,
            b"abcabcabbbbbbbbbbbbb".to_vec()
        );
        Ok(())
    }

    #[test]
    fn rejects_corrupt_streams() {
        assert!(decompress(&[5, 1, 2], 6).is_err(), "literal past the end");
        assert!(
            decompress(&[(1 << 5), 0], 3).is_err(),
            "reference before the start"
        );
        assert!(decompress(&[0, 1], 5).is_err(), "short output");
        assert!(decompress(&[1, 1, 2], 1).is_err(), "long output");
        assert!(
            decompress(&[(7 << 5)], 10).is_err(),
            "cut inside a reference"
        );
    }
}
