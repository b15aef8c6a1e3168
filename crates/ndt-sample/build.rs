//! Build script of ndt-sample: enables the AVX-512VL compilation of the radius query
//! (`cfg(ndt_avx512)`) only on compilers where the AVX-512 target features are stable (Rust
//! 1.89, now also the workspace's minimum; the check stays so the crate alone still builds on an
//! older compiler, without that path).

use std::process::Command;

fn main() {
    println!("cargo::rustc-check-cfg=cfg(ndt_avx512)");
    println!("cargo::rerun-if-env-changed=RUSTC");
    let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into());
    let minor = Command::new(rustc)
        .arg("--version")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .and_then(|v| {
            // "rustc 1.95.0 (59807616e 2026-04-14)"
            let mut parts = v.split_whitespace().nth(1)?.split('.');
            let major: u32 = parts.next()?.parse().ok()?;
            let minor: u32 = parts.next()?.parse().ok()?;
            (major == 1).then_some(minor)
        });
    if minor.is_some_and(|m| m >= 89) {
        println!("cargo::rustc-cfg=ndt_avx512");
    }
}
