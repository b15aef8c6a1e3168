//! `ndt describe` with the official checkpoint: the golden `official_small.pth.tar` and its
//! three cell files give the PyTorch eval descriptors (`descriptor_eval` of
//! `official_small_reference.safetensors`), read from the shared copies in `ndt_testkit::golden`.

use std::process::Command;

use ndt_index::Descriptors;

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

use ndt_testkit::golden::golden;

#[test]
fn official_checkpoint_reproduces_the_pytorch_descriptors() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("d.npy");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_ndt"));
    cmd.args(["describe", "--net-config", "official-small", "--weights"])
        .arg(golden("official_small.pth.tar"));
    for i in 0..3 {
        cmd.arg(golden(&format!("cells_{i}_ndt.bin")));
    }
    let run = cmd.arg("-o").arg(&out).output()?;
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let ours = Descriptors::read_npy(&out)?;
    let reference = candle_core::safetensors::load(
        golden("official_small_reference.safetensors"),
        &candle_core::Device::Cpu,
    )?;
    let expected = reference
        .get("descriptor_eval")
        .ok_or("no descriptor_eval in the reference")?;
    assert_eq!(expected.dims(), &[3, 32]);
    let expected = expected.flatten_all()?.to_vec1::<f32>()?;
    assert_eq!((ours.rows(), ours.dim()), (3, 32));
    for (i, (a, b)) in ours.as_slice().iter().zip(&expected).enumerate() {
        assert!((a - b).abs() <= 1e-5, "value {i}: ours {a}, PyTorch {b}");
    }
    Ok(())
}

#[test]
fn official_checkpoint_with_the_wrong_config_is_one_error_line() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("d.npy");
    let run = Command::new(env!("CARGO_BIN_EXE_ndt"))
        .args(["describe", "--weights"])
        .arg(golden("official_small.pth.tar"))
        .arg(golden("cells_0_ndt.bin"))
        .arg("-o")
        .arg(&out)
        .output()?;
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("do not match the network config"),
        "{stderr}"
    );
    assert!(!out.exists());
    Ok(())
}
