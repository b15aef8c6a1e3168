//! The pickle writer: protocol 4 without framing (framing is optional), the opcodes Python's own
//! pickler uses for plain values, so `pickle.load` in any Python 3.4+ reads the result.

use std::path::Path;

use super::Value;
use crate::PickleError;

/// How many items go in one `APPENDS` / `SETITEMS` batch (as Python's pickler).
const BATCH: usize = 1000;

/// Encodes `value` as a complete pickle (`PROTO 4` ... `STOP`).
pub fn to_bytes(value: &Value) -> Vec<u8> {
    let mut enc = Encoder::new(Vec::new());
    enc.value(value);
    enc.finish()
}

/// Writes `value` as a pickle to `path` atomically.
pub fn write(path: &Path, value: &Value) -> Result<(), PickleError> {
    ndt_fs::write(path, &to_bytes(value)).map_err(|e| PickleError::Io {
        path: e.path,
        source: e.source,
    })
}

/// A streaming pickle encoder over a byte buffer, for writers that do not want to build a
/// [`Value`] tree first (e.g. large training sets).
pub struct Encoder {
    out: Vec<u8>,
}

impl Encoder {
    /// Starts a pickle (writes `PROTO 4`).
    pub fn new(mut out: Vec<u8>) -> Self {
        out.extend_from_slice(&[0x80, 4]);
        Encoder { out }
    }

    /// Ends the pickle (`STOP`) and returns the bytes.
    pub fn finish(mut self) -> Vec<u8> {
        self.out.push(b'.');
        self.out
    }

    /// `None`.
    pub fn none(&mut self) {
        self.out.push(b'N');
    }

    /// A `bool`.
    pub fn bool(&mut self, b: bool) {
        self.out.push(if b { 0x88 } else { 0x89 });
    }

    /// An `int`.
    pub fn int(&mut self, i: i64) {
        if (0..=0xff).contains(&i) {
            self.out.extend_from_slice(&[b'K', i as u8]);
        } else if (0..=0xffff).contains(&i) {
            self.out.push(b'M');
            self.out.extend_from_slice(&(i as u16).to_le_bytes());
        } else if let Ok(v) = i32::try_from(i) {
            self.out.push(b'J');
            self.out.extend_from_slice(&v.to_le_bytes());
        } else {
            // LONG1: the shortest little-endian two's complement form.
            let bytes = i.to_le_bytes();
            let mut n = 8;
            while n > 1 {
                let top = bytes[n - 1];
                let next_sign = bytes[n - 2] & 0x80;
                if (top == 0 && next_sign == 0) || (top == 0xff && next_sign != 0) {
                    n -= 1;
                } else {
                    break;
                }
            }
            self.out.extend_from_slice(&[0x8a, n as u8]);
            self.out.extend_from_slice(&bytes[..n]);
        }
    }

    /// A `float`.
    pub fn float(&mut self, x: f64) {
        self.out.push(b'G');
        self.out.extend_from_slice(&x.to_be_bytes());
    }

    /// A `str`.
    pub fn str(&mut self, s: &str) {
        let b = s.as_bytes();
        if b.len() < 256 {
            self.out.extend_from_slice(&[0x8c, b.len() as u8]);
        } else if let Ok(n) = u32::try_from(b.len()) {
            self.out.push(b'X');
            self.out.extend_from_slice(&n.to_le_bytes());
        } else {
            self.out.push(0x8d);
            self.out.extend_from_slice(&(b.len() as u64).to_le_bytes());
        }
        self.out.extend_from_slice(b);
    }

    /// A `bytes`.
    pub fn bytes(&mut self, b: &[u8]) {
        if b.len() < 256 {
            self.out.extend_from_slice(&[b'C', b.len() as u8]);
        } else if let Ok(n) = u32::try_from(b.len()) {
            self.out.push(b'B');
            self.out.extend_from_slice(&n.to_le_bytes());
        } else {
            self.out.push(0x8e);
            self.out.extend_from_slice(&(b.len() as u64).to_le_bytes());
        }
        self.out.extend_from_slice(b);
    }

    /// Writes a list whose items `item` writes, `n` of them.
    pub fn list(&mut self, n: usize, mut item: impl FnMut(&mut Self, usize)) {
        self.out.push(b']');
        let mut i = 0;
        while i < n {
            let end = (i + BATCH).min(n);
            self.out.push(b'(');
            for k in i..end {
                item(self, k);
            }
            self.out.push(b'e');
            i = end;
        }
    }

    /// Writes a list of ints.
    pub fn int_list(&mut self, items: &[usize]) {
        self.list(items.len(), |e, k| e.int(items[k] as i64));
    }

    /// Writes a dict with `n` entries; `entry(enc, k)` writes the k-th key then its value.
    pub fn dict(&mut self, n: usize, mut entry: impl FnMut(&mut Self, usize)) {
        self.out.push(b'}');
        let mut i = 0;
        while i < n {
            let end = (i + BATCH).min(n);
            self.out.push(b'(');
            for k in i..end {
                entry(self, k);
            }
            self.out.push(b'u');
            i = end;
        }
    }

    fn tuple(&mut self, items: &[Value]) {
        match items.len() {
            0 => self.out.push(b')'),
            1..=3 => {
                for v in items {
                    self.value(v);
                }
                self.out.push(0x84 + items.len() as u8);
            }
            _ => {
                self.out.push(b'(');
                for v in items {
                    self.value(v);
                }
                self.out.push(b't');
            }
        }
    }

    /// Writes any [`Value`].
    pub fn value(&mut self, v: &Value) {
        match v {
            Value::None => self.none(),
            Value::Bool(b) => self.bool(*b),
            Value::Int(i) => self.int(*i),
            Value::Float(x) => self.float(*x),
            Value::Str(s) => self.str(s),
            Value::Bytes(b) => self.bytes(b),
            Value::List(items) => self.list(items.len(), |e, k| e.value(&items[k])),
            Value::Tuple(items) => self.tuple(items),
            Value::Dict(entries) => self.dict(entries.len(), |e, k| {
                e.value(&entries[k].0);
                e.value(&entries[k].1);
            }),
            Value::Set(items) => {
                self.out.push(0x8f);
                if !items.is_empty() {
                    self.out.push(b'(');
                    for v in items {
                        self.value(v);
                    }
                    self.out.push(0x90);
                }
            }
            Value::Global { module, name } => {
                self.str(module);
                self.str(name);
                self.out.push(0x93);
            }
            Value::Object {
                callable,
                args,
                state,
            } => {
                self.value(callable);
                self.value(args);
                self.out.push(b'R');
                if let Some(s) = state {
                    self.value(s);
                    self.out.push(b'b');
                }
            }
        }
    }
}
