//! A descriptor npy whose header declares a shape whose byte count overflows is an error naming
//! the file, not an overflow panic.

use ndt_index::Descriptors;

#[test]
fn a_shape_whose_byte_count_overflows_is_an_error() -> Result<(), Box<dyn std::error::Error>> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("huge.npy");
    // (2^62, 1) float64: rows x cols fits in a usize, rows x cols x 8 does not.
    let header = "{'descr': '<f8', 'fortran_order': False, 'shape': (4611686018427387904, 1), }";
    let mut text = header.to_string();
    while !(10 + text.len() + 1).is_multiple_of(64) {
        text.push(' ');
    }
    text.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(text.len() as u16).to_le_bytes());
    bytes.extend_from_slice(text.as_bytes());
    std::fs::write(&path, &bytes)?;
    let msg = Descriptors::read_npy(&path)
        .expect_err("an impossible shape")
        .to_string();
    assert!(
        msg.contains("huge.npy: shape (4611686018427387904, 1) too large"),
        "{msg}"
    );
    Ok(())
}
