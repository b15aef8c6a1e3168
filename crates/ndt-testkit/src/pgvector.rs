//! The PostgreSQL + pgvector server of the map-database tests: `scripts/pgvector-server.sh`
//! (started once, shared by the tests, stopped by `.ci/run`), or the server `NDT_PG_URL` names.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The repository's server script.
pub fn script() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../scripts/pgvector-server.sh")
}

/// Runs `scripts/pgvector-server.sh ACTION DIR`: (exit code, stdout trimmed, stderr).
pub fn run_script(action: &str, dir: &Path) -> Result<(i32, String, String), String> {
    let out = Command::new("bash")
        .arg(script())
        .arg(action)
        .arg(dir)
        .output()
        .map_err(|e| format!("cannot run {}: {e}", script().display()))?;
    Ok((
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).trim().to_string(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    ))
}

/// The server's URL: `NDT_PG_URL`, else the script's server in `dir` (started if needed).
/// `Ok(None)`, with the reason printed as `SKIPPED: ...`, only when the script says the
/// server cannot be installed here (exit 3); any other failure is an error.
pub fn server(dir: &Path) -> Result<Option<String>, String> {
    if let Ok(url) = std::env::var("NDT_PG_URL") {
        return Ok(Some(url));
    }
    started("start", dir)
}

/// The URL of the script's bare server in `dir` (the same PostgreSQL without the pgvector
/// extension; started if needed), with the same `Ok(None)` as [`server`].
pub fn bare_server(dir: &Path) -> Result<Option<String>, String> {
    started("start-bare", dir)
}

fn started(action: &str, dir: &Path) -> Result<Option<String>, String> {
    let (code, url, err) = run_script(action, dir)?;
    match code {
        0 => Ok(Some(url)),
        3 => {
            eprintln!("SKIPPED: no PostgreSQL + pgvector server can be installed here: {err}");
            Ok(None)
        }
        _ => Err(format!(
            "scripts/pgvector-server.sh {action} failed ({code}): {err}"
        )),
    }
}
