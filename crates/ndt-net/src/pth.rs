//! The PyTorch export: a `torch.save`-style zip checkpoint (`.pth.tar`) that the official code
//! loads with `load_state_dict(strict=True)` and that [`crate::NdtTransformer::import_weights`]
//! (candle's pickle reader) reads back.
//!
//! Layout (what `torch.save` writes since PyTorch 1.6):
//! - `archive/data.pkl`: a protocol-2 pickle of `{'epoch': 0, 'iter': 0, 'state_dict':
//!   OrderedDict(name -> tensor)}`, each tensor `torch._utils._rebuild_tensor_v2(storage, 0,
//!   size, stride, False, OrderedDict())` whose storage is a persistent id `('storage',
//!   torch.FloatStorage | torch.LongStorage | torch.DoubleStorage, key, 'cpu', numel)`;
//! - `archive/data/<key>`: the raw little-endian bytes of each storage (one per tensor, aligned
//!   to 64 bytes in the zip so `torch.load(mmap=True)` works);
//! - `archive/.format_version` (`1`), `archive/.storage_alignment` (`64`), `archive/byteorder`
//!   (`little`) and `archive/version` (`3`), as PyTorch 2 writes them.
//!
//! Only the opcodes torch's `weights_only` unpickler and candle's reader both accept are used.

use std::io::Write;
use std::path::Path;

use candle_core::{DType, Device, Tensor};

use crate::NetError;

/// Root folder of the records inside the zip.
const ARCHIVE: &str = "archive";

/// A protocol-2 pickle under construction.
struct Pickle(Vec<u8>);

impl Pickle {
    fn new() -> Self {
        Pickle(vec![0x80, 2]) // PROTO 2
    }
    fn op(&mut self, op: u8) {
        self.0.push(op);
    }
    fn mark(&mut self) {
        self.op(b'(');
    }
    fn global(&mut self, module: &str, name: &str) {
        self.op(b'c');
        self.0.extend_from_slice(module.as_bytes());
        self.0.push(b'\n');
        self.0.extend_from_slice(name.as_bytes());
        self.0.push(b'\n');
    }
    fn str(&mut self, s: &str) {
        self.op(b'X'); // BINUNICODE
        self.0.extend_from_slice(&(s.len() as u32).to_le_bytes());
        self.0.extend_from_slice(s.as_bytes());
    }
    fn int(&mut self, v: usize) {
        if v < 256 {
            self.op(b'K'); // BININT1
            self.0.push(v as u8);
        } else if v <= i32::MAX as usize {
            self.op(b'J'); // BININT
            self.0.extend_from_slice(&(v as i32).to_le_bytes());
        } else {
            // LONG1: 8 little-endian two's-complement bytes (v < 2^63, so the sign bit is 0).
            self.op(0x8a);
            self.0.push(8);
            self.0.extend_from_slice(&(v as u64).to_le_bytes());
        }
    }
    fn tuple(&mut self, items: &[usize]) {
        match items {
            [] => self.op(b')'),
            _ => {
                self.mark();
                items.iter().for_each(|&v| self.int(v));
                self.op(b't');
            }
        }
    }
    fn ordered_dict(&mut self) {
        self.global("collections", "OrderedDict");
        self.op(b')');
        self.op(b'R');
    }
}

/// The storage class and element bytes of a tensor dtype the export writes.
fn storage_of(dtype: DType) -> Option<&'static str> {
    match dtype {
        DType::F32 => Some("FloatStorage"),
        DType::F64 => Some("DoubleStorage"),
        DType::I64 => Some("LongStorage"),
        _ => None,
    }
}

/// The raw little-endian bytes of a contiguous CPU copy of `t`.
fn raw_bytes(t: &Tensor) -> candle_core::Result<Vec<u8>> {
    let t = t.to_device(&Device::Cpu)?.flatten_all()?;
    Ok(match t.dtype() {
        DType::F32 => t
            .to_vec1::<f32>()?
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect(),
        DType::F64 => t
            .to_vec1::<f64>()?
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect(),
        DType::I64 => t
            .to_vec1::<i64>()?
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect(),
        other => candle_core::bail!("no storage type for {other:?}"),
    })
}

/// The zip archive of a `state_dict` (`tensors` in the order given: PyTorch keeps it), as bytes.
pub(crate) fn checkpoint_bytes(
    tensors: &[(String, Tensor)],
    path: &Path,
) -> Result<Vec<u8>, NetError> {
    let bad = |reason: String| NetError::BadWeightFile {
        path: path.to_path_buf(),
        reason,
    };
    let mut p = Pickle::new();
    p.op(b'}'); // the checkpoint dict
    p.mark();
    p.str("epoch");
    p.int(0);
    p.str("iter");
    p.int(0);
    p.str("state_dict");
    p.ordered_dict();
    p.mark();
    let mut storages = Vec::with_capacity(tensors.len());
    for (key, (name, t)) in tensors.iter().enumerate() {
        let class = storage_of(t.dtype()).ok_or_else(|| {
            bad(format!(
                "tensor {name}: dtype {:?} has no storage type",
                t.dtype()
            ))
        })?;
        let dims = t.dims();
        let numel: usize = dims.iter().product();
        // C-order strides of the size.
        let mut stride = vec![1usize; dims.len()];
        for i in (0..dims.len().saturating_sub(1)).rev() {
            stride[i] = stride[i + 1] * dims[i + 1];
        }
        p.str(name);
        p.global("torch._utils", "_rebuild_tensor_v2");
        p.mark();
        p.mark();
        p.str("storage");
        p.global("torch", class);
        p.str(&key.to_string());
        p.str("cpu");
        p.int(numel);
        p.op(b't');
        p.op(b'Q'); // BINPERSID
        p.int(0); // storage offset
        p.tuple(dims);
        p.tuple(&stride);
        p.op(0x89); // NEWFALSE: requires_grad
        p.ordered_dict(); // backward hooks
        p.op(b't');
        p.op(b'R');
        storages.push(raw_bytes(t)?);
    }
    p.op(b'u'); // SETITEMS of the state dict
    p.op(b'u'); // SETITEMS of the checkpoint dict
    p.op(b'.');

    let zip_err = |e: zip::result::ZipError| bad(format!("cannot write the zip archive: {e}"));
    let io_err = |e: std::io::Error| bad(format!("cannot write the zip archive: {e}"));
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let total: usize = storages.iter().map(Vec::len).sum::<usize>() + p.0.len();
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Stored)
        .large_file(total >= u32::MAX as usize / 2)
        .with_alignment(64);
    let mut record = |name: &str, bytes: &[u8]| -> Result<(), NetError> {
        zip.start_file(format!("{ARCHIVE}/{name}"), opts)
            .map_err(zip_err)?;
        zip.write_all(bytes).map_err(io_err)
    };
    record("data.pkl", &p.0)?;
    record(".format_version", b"1")?;
    record(".storage_alignment", b"64")?;
    record("byteorder", b"little")?;
    for (key, bytes) in storages.iter().enumerate() {
        record(&format!("data/{key}"), bytes)?;
    }
    record("version", b"3\n")?;
    Ok(zip.finish().map_err(zip_err)?.into_inner())
}
