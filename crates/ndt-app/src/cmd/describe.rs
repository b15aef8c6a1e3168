//! `ndt describe`: NDT cell files to a descriptor matrix.
//!
//! ```text
//! ndt describe --weights W CELLS... --output FILE.npy [--net-config PRESET|JSON] [--batch 8]
//! ```
//!
//! - CELLS: cell files (`.ndt` own format, anything else the official `[N, 12]` float64 layout)
//!   and/or directories; a directory contributes its `*.ndt` and `*_ndt.bin` files (any name
//!   encoding), sorted by name; its subdirectories and other files are named in one note on
//!   stderr. Row `i` of the output is the `i`-th file in that order (the order is printed with
//!   `--list`).
//! - The output is a `[n, output_dim]` float32 npy, written atomically once every file has been
//!   described (an existing file is replaced); any error (missing or malformed file, a cell
//!   count other than the network's `n_cells`, weights that do not fit the config) is one error
//!   line, exit 1, nothing written. An output that is an input (`--weights`, a cell file, a
//!   `--net-config` file) is refused before any work, naming both.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Result, bail};
use ndt_fs::{InputGuard, Output};
use ndt_index::Descriptors;
use ndt_net::describe_many;

use super::dir_inputs::{Entry, list_dir, name_ends_with};
use super::net_args::{NetArgs, read_cells_for};

/// Arguments of `ndt describe`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The network.
    #[command(flatten)]
    pub net: NetArgs,
    /// Cell files or directories of them.
    #[arg(required = true, value_name = "CELLS")]
    pub inputs: Vec<PathBuf>,
    /// Output descriptor matrix (`.npy`, float32 `[n, output_dim]`); an existing file is
    /// replaced, an input (weights, cell file) is refused.
    #[arg(short, long, value_name = "FILE.npy")]
    pub output: PathBuf,
    /// Clouds per network forward.
    #[arg(long, default_value_t = 8, value_name = "N")]
    pub batch: usize,
    /// Print the input files in row order.
    #[arg(long)]
    pub list: bool,
}

/// What a directory input does with one of its files: cell files are `*.ndt` and `*_ndt.bin`.
fn classify(path: &Path) -> Entry {
    if name_ends_with(path, ".ndt") || name_ends_with(path, "_ndt.bin") {
        Entry::Take
    } else {
        Entry::Other
    }
}

/// The cell files of the inputs, directories expanded (sorted by name; what a directory holds
/// besides is named on stderr).
pub fn expand_inputs(inputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for input in inputs {
        if input.is_dir() {
            let found = list_dir("ndt describe", input, "cell", classify)?;
            if found.is_empty() {
                bail!(
                    "{}: no cell files (*.ndt, *_ndt.bin) in this directory",
                    input.display()
                );
            }
            files.extend(found);
        } else if input.is_file() {
            files.push(input.clone());
        } else {
            bail!("{}: no such file or directory", input.display());
        }
    }
    Ok(files)
}

/// A non-finite descriptor as an error naming the cell file of its row and the weights.
fn name_the_row(err: ndt_index::IndexError, files: &[PathBuf], weights: &Path) -> anyhow::Error {
    match err {
        ndt_index::IndexError::NonFinite {
            row, col, value, ..
        } if row < files.len() => anyhow::anyhow!(
            "{}: the network with weights {} gives a non-finite descriptor ({value} in column \
             {col} of output row {row}); check these cells and the weights",
            files[row].display(),
            weights.display()
        ),
        other => other.into(),
    }
}

/// Runs `ndt describe`.
pub fn run(args: Args) -> Result<()> {
    if args.batch == 0 {
        bail!("--batch must be at least 1");
    }
    if args.output.is_dir() {
        bail!(
            "{}: is a directory, expected an .npy file path",
            args.output.display()
        );
    }
    let files = expand_inputs(&args.inputs)?;
    let mut guard = InputGuard::new(args.inputs.iter().chain(&files).map(PathBuf::as_path));
    args.net.guard(&mut guard);
    guard.check(Output::File(&args.output))?;
    let net = args.net.load()?;
    let cfg = net.config().clone();
    let progress = ndt_app::progress::bar(files.len() as u64, "clouds");
    let start = Instant::now();
    let rows = describe_many::<anyhow::Error, _, _>(
        &net,
        files.len(),
        args.batch,
        |i| read_cells_for(&files[i], cfg.n_cells),
        |done| progress.set_position(done as u64),
    );
    progress.finish_and_clear();
    let rows = rows?;
    let descriptors = Descriptors::from_vec(rows, cfg.output_dim, "descriptors")
        .map_err(|e| name_the_row(e, &files, &args.net.weights))?;
    descriptors.write_npy(&args.output)?;
    let wall_s = start.elapsed().as_secs_f64();
    if args.list {
        for (i, f) in files.iter().enumerate() {
            println!("{i}\t{}", f.display());
        }
    }
    println!(
        "ndt describe: {} clouds -> {} [{} x {}] in {wall_s:.3} s ({:.1} ms per cloud)",
        files.len(),
        args.output.display(),
        descriptors.rows(),
        descriptors.dim(),
        1e3 * wall_s / files.len().max(1) as f64
    );
    Ok(())
}
