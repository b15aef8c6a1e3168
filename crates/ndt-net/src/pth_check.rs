//! The bounded check of a `.pth.tar` zip before candle's pickle reader sees it.
//!
//! candle copies a memo-shared object at every reference (a few hundred bytes of lists that
//! each hold two references to the previous one expand to gigabytes), allocates every length
//! the pickle declares before reading it, and allocates every tensor at its declared shape. So
//! before candle reads a checkpoint: every zip entry may declare at most the file's length
//! (a stored `torch.save` archive always does; a deflate bomb does not); each `*/data.pkl` is
//! decoded by `ndt-pickle` (lengths checked against the data, decoded tree within
//! [`ndt_pickle::expansion_limit`] of its length, nesting within [`ndt_pickle::MAX_DEPTH`]);
//! and every tensor's storage entry exists and holds the elements the tensor reads. Memory
//! and time of the check are linear in the file size.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;

use ndt_pickle::Value;

use crate::NetError;

/// Checks the torch zip at `path` (see the module doc); an error names the file and the entry.
pub(crate) fn check_torch_zip(path: &Path) -> Result<(), NetError> {
    let bad = |reason: String| NetError::BadWeightFile {
        path: path.to_path_buf(),
        reason,
    };
    let io = |source| NetError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let file_len = file.metadata().map_err(io)?.len();
    let mut zip = zip::ZipArchive::new(std::io::BufReader::new(file))
        .map_err(|e| bad(format!("not a readable zip archive: {e}")))?;
    let mut sizes = BTreeMap::new();
    for i in 0..zip.len() {
        let entry = zip
            .by_index_raw(i)
            .map_err(|e| bad(format!("zip entry {i}: {e}")))?;
        let name = entry
            .name()
            .map_err(|e| bad(format!("zip entry {i}: {e}")))?
            .into_owned();
        if entry.size() > file_len {
            return Err(bad(format!(
                "zip entry {name} declares {} bytes, more than the whole file ({file_len} bytes)",
                entry.size()
            )));
        }
        sizes.insert(name, entry.size());
    }
    let pickles: Vec<String> = sizes
        .keys()
        .filter(|n| n.ends_with("data.pkl"))
        .cloned()
        .collect();
    for name in pickles {
        let mut bytes = Vec::new();
        zip.by_name(&name)
            .map_err(|e| bad(format!("{name}: {e}")))?
            .take(file_len)
            .read_to_end(&mut bytes)
            .map_err(|e| bad(format!("{name}: {e}")))?;
        let value = ndt_pickle::parse(&bytes, Path::new(&name)).map_err(|e| match e {
            ndt_pickle::PickleError::Decode {
                offset, message, ..
            } => bad(format!("{name}: pickle byte {offset}: {message}")),
            other => bad(other.to_string()),
        })?;
        let prefix = name.strip_suffix("data.pkl").unwrap_or_default();
        check_tensors(&value, prefix, &sizes).map_err(|m| bad(format!("{name}: {m}")))?;
    }
    Ok(())
}

/// Bytes per element of a torch storage class, where known.
fn element_bytes(class: &str) -> Option<u64> {
    Some(match class {
        "DoubleStorage" | "LongStorage" => 8,
        "FloatStorage" | "IntStorage" => 4,
        "HalfStorage" | "BFloat16Storage" | "ShortStorage" => 2,
        "CharStorage" | "ByteStorage" | "BoolStorage" => 1,
        _ => return None,
    })
}

/// Every `torch._utils._rebuild_tensor*(storage, offset, size, stride, ...)` in `value`: its
/// storage entry `{prefix}data/{key}` exists and holds `numel` elements, and `offset` plus the
/// tensor's element count fits in `numel`.
fn check_tensors(value: &Value, prefix: &str, sizes: &BTreeMap<String, u64>) -> Result<(), String> {
    match value {
        Value::List(v) | Value::Tuple(v) | Value::Set(v) => {
            v.iter().try_for_each(|x| check_tensors(x, prefix, sizes))
        }
        Value::Dict(entries) => entries.iter().try_for_each(|(k, v)| {
            check_tensors(k, prefix, sizes)?;
            check_tensors(v, prefix, sizes)
        }),
        Value::Object {
            callable,
            args,
            state,
        } => {
            if let Value::Global { module, name } = callable.as_ref()
                && module == "torch._utils"
                && name.starts_with("_rebuild_tensor")
            {
                check_tensor(args, prefix, sizes)?;
            }
            check_tensors(args, prefix, sizes)?;
            match state {
                Some(s) => check_tensors(s, prefix, sizes),
                None => Ok(()),
            }
        }
        _ => Ok(()),
    }
}

fn check_tensor(args: &Value, prefix: &str, sizes: &BTreeMap<String, u64>) -> Result<(), String> {
    let Some([storage, offset, shape, ..]) = args.as_seq() else {
        return Err("a tensor without (storage, offset, size, stride)".into());
    };
    let Value::Object {
        callable,
        args: pid,
        ..
    } = storage
    else {
        return Err("a tensor whose storage is no persistent id".into());
    };
    let (module, name) = ndt_pickle::PERSISTENT_LOAD;
    let is_pid = matches!(callable.as_ref(), Value::Global { module: m, name: n }
        if m == module && n == name);
    let Some([_, class, key, _, numel]) = pid.as_seq().filter(|_| is_pid) else {
        return Err("a tensor storage that is no ('storage', class, key, location, numel)".into());
    };
    let (Some(key), Some(numel)) = (
        key.as_str(),
        numel.as_i64().and_then(|n| u64::try_from(n).ok()),
    ) else {
        return Err("a tensor storage without a key and an element count".into());
    };
    let entry = format!("{prefix}data/{key}");
    let Some(&have) = sizes.get(&entry) else {
        return Err(format!("tensor storage {entry} is not in the archive"));
    };
    if let Value::Global { name, .. } = class
        && let Some(bytes) = element_bytes(name)
        && numel.checked_mul(bytes).is_none_or(|need| need > have)
    {
        return Err(format!(
            "tensor storage {entry} declares {numel} elements of {bytes} bytes, the entry holds {have} bytes"
        ));
    }
    let offset = offset.as_i64().and_then(|o| u64::try_from(o).ok());
    let count = shape.as_seq().and_then(|dims| {
        dims.iter().try_fold(1u64, |acc, d| {
            d.as_i64()
                .and_then(|d| u64::try_from(d).ok())
                .and_then(|d| acc.checked_mul(d))
        })
    });
    match (offset, count) {
        (Some(o), Some(c)) if o.checked_add(c).is_some_and(|end| end <= numel) => Ok(()),
        _ => Err(format!(
            "a tensor of storage {entry} reads past its {numel} elements (or has a bad offset or size)"
        )),
    }
}
