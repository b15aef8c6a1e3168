//! The pickle reader: a small stack machine over the opcodes of protocols 0-5 that builds
//! containers in an arena (so `MEMOIZE`d containers filled later are seen filled, as in Python),
//! then turns the result into a [`Value`] tree. Nothing is imported or executed: globals stay
//! names, calls stay [`Value::Object`]s, except numpy scalars, which are decoded to numbers.
//!
//! Bounded memory and time: the stack machine does a bounded amount of work per opcode, so its
//! arena is linear in the file size. The [`Value`] tree copies an object at every memo reference
//! (a tree has no sharing), so a few hundred bytes of lists that each hold two references to the
//! previous list would expand to gigabytes; the conversion therefore has a budget of
//! [`EXPANSION_PER_BYTE`] bytes of tree per byte of file plus [`EXPANSION_FLOOR`] (a tree node
//! costs `size_of::<Value>()`, a string or bytes its length too) and refuses a pickle that needs
//! more with an error naming the file. Every real benchmark pickle needs a few bytes of tree per
//! byte of file. Nesting deeper than [`MAX_DEPTH`] is refused too.

use std::collections::HashMap;
use std::path::Path;

use super::Value;
use crate::PickleError;

/// The callable of a persistent id (`BINPERSID` / `PERSID`): the reader keeps the id as a
/// [`Value::Object`] whose callable is `pickle.persistent_load` and whose args are the id.
pub const PERSISTENT_LOAD: (&str, &str) = ("pickle", "persistent_load");

/// Deepest nesting converted to a [`Value`] (also stops self-referencing structures).
pub const MAX_DEPTH: usize = 256;

/// Bytes of [`Value`] tree allowed per byte of pickle (see the module doc).
pub const EXPANSION_PER_BYTE: usize = 64;

/// Bytes of [`Value`] tree allowed whatever the file size (see the module doc).
pub const EXPANSION_FLOOR: usize = 64 << 20;

/// The most bytes of [`Value`] tree [`parse`] builds from a pickle of `len` bytes.
pub fn expansion_limit(len: usize) -> usize {
    len.saturating_mul(EXPANSION_PER_BYTE)
        .saturating_add(EXPANSION_FLOOR)
}

/// Counts the bytes of tree built against [`expansion_limit`].
struct Budget {
    left: usize,
    limit: usize,
}

impl Budget {
    /// Takes `bytes` from the budget; false when it is spent.
    fn take(&mut self, bytes: usize) -> bool {
        match self.left.checked_sub(bytes) {
            Some(left) => {
                self.left = left;
                true
            }
            None => false,
        }
    }
}

/// Reads and parses the pickle file at `path`.
pub fn read(path: &Path) -> Result<Value, PickleError> {
    let bytes = std::fs::read(path).map_err(|source| PickleError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&bytes, path)
}

/// Parses pickle `bytes`; `path` only names the source in errors.
pub fn parse(bytes: &[u8], path: &Path) -> Result<Value, PickleError> {
    let mut vm = Vm {
        bytes,
        pos: 0,
        path,
        nodes: Vec::new(),
        stack: Vec::new(),
        marks: Vec::new(),
        memo: HashMap::new(),
        dict_states: HashMap::new(),
    };
    let root = vm.run()?;
    let limit = expansion_limit(bytes.len());
    let mut budget = Budget { left: limit, limit };
    vm.to_value(root, 0, &mut budget)
}

/// A stack slot: scalars inline, everything else an arena index.
#[derive(Debug, Clone, Copy)]
enum Item {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Ref(usize),
}

/// An arena object.
#[derive(Debug)]
enum Node {
    Str(String),
    Bytes(Vec<u8>),
    List(Vec<Item>),
    Tuple(Vec<Item>),
    Dict(Vec<(Item, Item)>),
    Set(Vec<Item>),
    Global {
        module: String,
        name: String,
    },
    Object {
        callable: Item,
        args: Item,
        state: Option<Item>,
    },
}

struct Vm<'a> {
    bytes: &'a [u8],
    pos: usize,
    path: &'a Path,
    nodes: Vec<Node>,
    stack: Vec<Item>,
    marks: Vec<usize>,
    memo: HashMap<u64, Item>,
    /// `BUILD` states of dicts (torch's `state_dict` is an `OrderedDict` with `_metadata`), by
    /// arena index: such a dict becomes `OrderedDict(dict)` with the state.
    dict_states: HashMap<usize, Item>,
}

impl<'a> Vm<'a> {
    fn err_at(&self, offset: usize, message: impl Into<String>) -> PickleError {
        PickleError::Decode {
            path: self.path.to_path_buf(),
            offset,
            message: message.into(),
        }
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], PickleError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.bytes.len());
        match end {
            Some(end) => {
                let s = &self.bytes[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            None => Err(self.err_at(
                self.pos,
                format!(
                    "truncated: {what} needs {n} bytes, {} left",
                    self.bytes.len() - self.pos
                ),
            )),
        }
    }

    fn u8(&mut self) -> Result<u8, PickleError> {
        Ok(self.take(1, "argument")?[0])
    }

    fn u16(&mut self) -> Result<u16, PickleError> {
        let b = self.take(2, "argument")?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }

    fn u32(&mut self) -> Result<u32, PickleError> {
        let b = self.take(4, "argument")?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64(&mut self) -> Result<u64, PickleError> {
        let b = self.take(8, "argument")?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    fn len(&mut self, n: u64) -> Result<usize, PickleError> {
        usize::try_from(n).map_err(|_| self.err_at(self.pos, format!("length {n} too large")))
    }

    /// A text line argument (protocol 0), without its trailing newline, as bytes.
    fn line_bytes(&mut self) -> Result<&'a [u8], PickleError> {
        let start = self.pos;
        let rest = &self.bytes[self.pos..];
        let Some(nl) = rest.iter().position(|&b| b == b'\n') else {
            return Err(self.err_at(start, "truncated: text argument without a newline"));
        };
        self.pos += nl + 1;
        Ok(&rest[..nl])
    }

    /// A text line argument (protocol 0), without its trailing newline.
    fn line(&mut self) -> Result<&'a str, PickleError> {
        let start = self.pos;
        let line = self.line_bytes()?;
        std::str::from_utf8(line).map_err(|_| self.err_at(start, "text argument is not UTF-8"))
    }

    /// The `UNICODE` argument of protocol 0: `raw-unicode-escape` text (latin-1 bytes, and
    /// `\uXXXX` / `\UXXXXXXXX` for everything else, backslashes included).
    fn raw_unicode_line(&mut self) -> Result<String, PickleError> {
        let start = self.pos;
        let line = self.line_bytes()?;
        let mut out = String::with_capacity(line.len());
        let mut i = 0;
        while i < line.len() {
            let b = line[i];
            let width = match (b, line.get(i + 1)) {
                (b'\\', Some(b'u')) => 4,
                (b'\\', Some(b'U')) => 8,
                _ => 0,
            };
            if width == 0 {
                out.push(char::from(b));
                i += 1;
                continue;
            }
            let c = line
                .get(i + 2..i + 2 + width)
                .and_then(|h| std::str::from_utf8(h).ok())
                .and_then(|h| u32::from_str_radix(h, 16).ok())
                .and_then(char::from_u32)
                .ok_or_else(|| {
                    self.err_at(start + i, "UNICODE argument with a bad \\u or \\U escape")
                })?;
            out.push(c);
            i += 2 + width;
        }
        Ok(out)
    }

    fn utf8(&mut self, n: usize) -> Result<String, PickleError> {
        let start = self.pos;
        let b = self.take(n, "string")?;
        String::from_utf8(b.to_vec()).map_err(|_| self.err_at(start, "string is not valid UTF-8"))
    }

    fn push_node(&mut self, node: Node) {
        self.nodes.push(node);
        self.stack.push(Item::Ref(self.nodes.len() - 1));
    }

    fn pop(&mut self, op_pos: usize) -> Result<Item, PickleError> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err(self.err_at(op_pos, "stack underflow"));
        }
        self.stack
            .pop()
            .ok_or_else(|| self.err_at(op_pos, "stack underflow"))
    }

    fn top(&self, op_pos: usize) -> Result<Item, PickleError> {
        self.stack
            .last()
            .copied()
            .ok_or_else(|| self.err_at(op_pos, "stack underflow"))
    }

    /// Pops everything down to the last MARK (and the mark).
    fn pop_mark(&mut self, op_pos: usize) -> Result<Vec<Item>, PickleError> {
        let Some(mark) = self.marks.pop() else {
            return Err(self.err_at(op_pos, "no MARK on the stack"));
        };
        Ok(self.stack.split_off(mark))
    }

    fn node_mut(
        &mut self,
        item: Item,
        op_pos: usize,
        what: &str,
    ) -> Result<&mut Node, PickleError> {
        match item {
            Item::Ref(i) if i < self.nodes.len() => Ok(&mut self.nodes[i]),
            _ => Err(self.err_at(op_pos, format!("{what}: target is not a container"))),
        }
    }

    fn append(&mut self, target: Item, items: Vec<Item>, op_pos: usize) -> Result<(), PickleError> {
        match self.node_mut(target, op_pos, "APPEND")? {
            Node::List(v) | Node::Set(v) => {
                v.extend(items);
                Ok(())
            }
            _ => Err(self.err_at(op_pos, "APPEND: target is not a list")),
        }
    }

    fn set_items(
        &mut self,
        target: Item,
        items: Vec<Item>,
        op_pos: usize,
    ) -> Result<(), PickleError> {
        if !items.len().is_multiple_of(2) {
            return Err(self.err_at(op_pos, "SETITEMS: odd number of items"));
        }
        let Node::Dict(entries) = self.node_mut(target, op_pos, "SETITEM")? else {
            return Err(self.err_at(op_pos, "SETITEM: target is not a dict"));
        };
        // Repeated keys are resolved when the tree is built (see `dedup_keys`).
        entries.extend(items.chunks(2).map(|kv| (kv[0], kv[1])));
        Ok(())
    }

    fn global(&self, item: Item) -> Option<(&str, &str)> {
        match item {
            Item::Ref(i) => match self.nodes.get(i) {
                Some(Node::Global { module, name }) => Some((module, name)),
                _ => None,
            },
            _ => None,
        }
    }

    fn str_of(&self, item: Item) -> Option<&str> {
        match item {
            Item::Ref(i) => match self.nodes.get(i) {
                Some(Node::Str(s)) => Some(s),
                _ => None,
            },
            _ => None,
        }
    }

    fn tuple_of(&self, item: Item) -> Option<&[Item]> {
        match item {
            Item::Ref(i) => match self.nodes.get(i) {
                Some(Node::Tuple(t)) => Some(t),
                _ => None,
            },
            _ => None,
        }
    }

    /// Decodes `numpy.core.multiarray.scalar(dtype, raw_bytes)` to a number.
    fn numpy_scalar(&self, args: Item, op_pos: usize) -> Result<Item, PickleError> {
        let bad = |m: &str| self.err_at(op_pos, format!("numpy scalar: {m}"));
        let t = self
            .tuple_of(args)
            .ok_or_else(|| bad("arguments are not a tuple"))?;
        let [dtype, data] = t else {
            return Err(bad("expected (dtype, bytes)"));
        };
        let Item::Ref(di) = *dtype else {
            return Err(bad("first argument is not a dtype"));
        };
        let Some(Node::Object {
            callable,
            args: dargs,
            state,
        }) = self.nodes.get(di)
        else {
            return Err(bad("first argument is not a dtype"));
        };
        if self.global(*callable) != Some(("numpy", "dtype")) {
            return Err(bad("first argument is not a numpy.dtype"));
        }
        let code = self
            .tuple_of(*dargs)
            .and_then(|a| a.first())
            .and_then(|&c| self.str_of(c))
            .ok_or_else(|| bad("dtype without a type code"))?;
        let order = state
            .and_then(|s| self.tuple_of(s))
            .and_then(|s| s.get(1))
            .and_then(|&o| self.str_of(o))
            .unwrap_or("<");
        let big = order == ">";
        let raw: &[u8] = match *data {
            Item::Ref(i) => match self.nodes.get(i) {
                Some(Node::Bytes(b)) => b,
                // Python 2 pickles give the raw bytes as a latin-1 str.
                _ => return Err(bad("second argument is not bytes")),
            },
            _ => return Err(bad("second argument is not bytes")),
        };
        let mut buf = [0u8; 8];
        let n = raw.len();
        let want = match code {
            "f8" | "i8" | "u8" => 8,
            "f4" | "i4" | "u4" => 4,
            "i2" | "u2" => 2,
            "i1" | "u1" | "b1" => 1,
            other => return Err(bad(&format!("unsupported dtype {other:?}"))),
        };
        if n != want {
            return Err(bad(&format!("dtype {code} needs {want} bytes, got {n}")));
        }
        if big {
            buf[..n].copy_from_slice(raw);
            buf[..n].reverse();
        } else {
            buf[..n].copy_from_slice(raw);
        }
        let le = |k: usize| {
            let mut a = [0u8; 8];
            a[..k].copy_from_slice(&buf[..k]);
            a
        };
        Ok(match code {
            "f8" => Item::Float(f64::from_le_bytes(buf)),
            "f4" => Item::Float(f32::from_le_bytes([buf[0], buf[1], buf[2], buf[3]]) as f64),
            "i8" => Item::Int(i64::from_le_bytes(buf)),
            "i4" => Item::Int(i32::from_le_bytes([buf[0], buf[1], buf[2], buf[3]]) as i64),
            "i2" => Item::Int(i16::from_le_bytes([buf[0], buf[1]]) as i64),
            "i1" => Item::Int(buf[0] as i8 as i64),
            "b1" => Item::Bool(buf[0] != 0),
            "u8" => {
                let v = u64::from_le_bytes(le(8));
                Item::Int(i64::try_from(v).map_err(|_| bad("uint64 value above i64::MAX"))?)
            }
            _ => Item::Int(u64::from_le_bytes(le(n)) as i64),
        })
    }

    fn reduce(&mut self, callable: Item, args: Item, op_pos: usize) -> Result<(), PickleError> {
        let is_scalar = matches!(
            self.global(callable),
            Some(("numpy.core.multiarray" | "numpy._core.multiarray", "scalar"))
        );
        let latin1 = (self.global(callable) == Some(("_codecs", "encode")))
            .then(|| self.tuple_of(args))
            .flatten()
            .and_then(|a| match a {
                [text, codec] if self.str_of(*codec) == Some("latin1") => self.str_of(*text),
                _ => None,
            })
            .map(|text| text.chars().map(|c| c as u32).collect::<Vec<u32>>());
        let ordered_dict = self.global(callable) == Some(("collections", "OrderedDict"))
            && self.tuple_of(args).is_some_and(<[Item]>::is_empty);
        if ordered_dict {
            // `OrderedDict()` (torch's state_dict), filled by SETITEMS: a dict in insertion
            // order, which a `Value::Dict` is.
            self.push_node(Node::Dict(Vec::new()));
        } else if is_scalar {
            let item = self.numpy_scalar(args, op_pos)?;
            self.stack.push(item);
        } else if let Some(code_points) = latin1 {
            // Protocol 2 writes `bytes` as `_codecs.encode(text, "latin1")`.
            let bytes = code_points
                .into_iter()
                .map(|c| {
                    u8::try_from(c).map_err(|_| self.err_at(op_pos, "latin1 text above U+00FF"))
                })
                .collect::<Result<Vec<u8>, PickleError>>()?;
            self.push_node(Node::Bytes(bytes));
        } else {
            self.push_node(Node::Object {
                callable,
                args,
                state: None,
            });
        }
        Ok(())
    }

    fn int_from_le(&self, b: &[u8], op_pos: usize) -> Result<i64, PickleError> {
        if b.is_empty() {
            return Ok(0);
        }
        let neg = b[b.len() - 1] & 0x80 != 0;
        if b.len() > 8 {
            let pad = if neg { 0xff } else { 0 };
            if b[8..].iter().any(|&x| x != pad) {
                return Err(self.err_at(op_pos, "integer does not fit in 64 bits"));
            }
        }
        let mut a = if neg { [0xffu8; 8] } else { [0u8; 8] };
        let k = b.len().min(8);
        a[..k].copy_from_slice(&b[..k]);
        let v = i64::from_le_bytes(a);
        if (v < 0) != neg {
            return Err(self.err_at(op_pos, "integer does not fit in 64 bits"));
        }
        Ok(v)
    }

    fn memo_put(&mut self, key: u64, op_pos: usize) -> Result<(), PickleError> {
        let top = self.top(op_pos)?;
        self.memo.insert(key, top);
        Ok(())
    }

    fn memo_get(&mut self, key: u64, op_pos: usize) -> Result<(), PickleError> {
        match self.memo.get(&key) {
            Some(&item) => {
                self.stack.push(item);
                Ok(())
            }
            None => Err(self.err_at(op_pos, format!("memo key {key} was never stored"))),
        }
    }

    /// A `Global` node, not pushed on the stack.
    fn push_global(&mut self, module: &str, name: &str) -> Item {
        self.nodes.push(Node::Global {
            module: module.to_string(),
            name: name.to_string(),
        });
        Item::Ref(self.nodes.len() - 1)
    }

    fn run(&mut self) -> Result<Item, PickleError> {
        loop {
            let op_pos = self.pos;
            if self.pos >= self.bytes.len() {
                return Err(self.err_at(op_pos, "truncated: no STOP opcode"));
            }
            let op = self.u8()?;
            match op {
                0x80 => {
                    let proto = self.u8()?;
                    if proto > 5 {
                        return Err(self.err_at(op_pos, format!("unsupported protocol {proto}")));
                    }
                }
                0x95 => {
                    let _frame_len = self.u64()?;
                }
                b'.' => return self.pop(op_pos),
                b'(' => self.marks.push(self.stack.len()),
                b'0' => {
                    self.pop(op_pos)?;
                }
                b'1' => {
                    self.pop_mark(op_pos)?;
                }
                b'2' => {
                    let top = self.top(op_pos)?;
                    self.stack.push(top);
                }
                b'N' => self.stack.push(Item::None),
                0x88 => self.stack.push(Item::Bool(true)),
                0x89 => self.stack.push(Item::Bool(false)),
                b'J' => {
                    let v = self.u32()? as i32;
                    self.stack.push(Item::Int(v as i64));
                }
                b'K' => {
                    let v = self.u8()?;
                    self.stack.push(Item::Int(v as i64));
                }
                b'M' => {
                    let v = self.u16()?;
                    self.stack.push(Item::Int(v as i64));
                }
                0x8a => {
                    let n = self.u8()? as usize;
                    let b = self.take(n, "LONG1")?;
                    let v = self.int_from_le(b, op_pos)?;
                    self.stack.push(Item::Int(v));
                }
                0x8b => {
                    let n = self.u32()? as i32;
                    let n = usize::try_from(n)
                        .map_err(|_| self.err_at(op_pos, "LONG4 with a negative length"))?;
                    let b = self.take(n, "LONG4")?;
                    let v = self.int_from_le(b, op_pos)?;
                    self.stack.push(Item::Int(v));
                }
                b'I' | b'L' => {
                    let line = self.line()?;
                    let t = line.trim_end_matches('L');
                    let item = match t {
                        "00" => Item::Bool(false),
                        "01" => Item::Bool(true),
                        _ => Item::Int(t.parse().map_err(|_| {
                            self.err_at(op_pos, format!("bad integer literal {line:?}"))
                        })?),
                    };
                    self.stack.push(item);
                }
                b'G' => {
                    let b = self.take(8, "BINFLOAT")?;
                    let mut a = [0u8; 8];
                    a.copy_from_slice(b);
                    self.stack.push(Item::Float(f64::from_be_bytes(a)));
                }
                b'F' => {
                    let line = self.line()?;
                    let v = line
                        .parse()
                        .map_err(|_| self.err_at(op_pos, format!("bad float literal {line:?}")))?;
                    self.stack.push(Item::Float(v));
                }
                0x8c => {
                    let n = self.u8()? as usize;
                    let s = self.utf8(n)?;
                    self.push_node(Node::Str(s));
                }
                b'X' => {
                    let n = self.u32()? as usize;
                    let s = self.utf8(n)?;
                    self.push_node(Node::Str(s));
                }
                0x8d => {
                    let n = self.u64()?;
                    let n = self.len(n)?;
                    let s = self.utf8(n)?;
                    self.push_node(Node::Str(s));
                }
                b'V' => {
                    let s = self.raw_unicode_line()?;
                    self.push_node(Node::Str(s));
                }
                b'U' | b'T' => {
                    // Python 2 byte strings: kept as str (latin-1).
                    let n = if op == b'U' {
                        self.u8()? as usize
                    } else {
                        self.u32()? as usize
                    };
                    let b = self.take(n, "string")?;
                    let s = b.iter().map(|&c| c as char).collect();
                    self.push_node(Node::Str(s));
                }
                b'S' => {
                    let line = self.line()?;
                    let s = line.trim_matches(|c| c == '\'' || c == '"').to_string();
                    self.push_node(Node::Str(s));
                }
                b'C' => {
                    let n = self.u8()? as usize;
                    let b = self.take(n, "bytes")?.to_vec();
                    self.push_node(Node::Bytes(b));
                }
                b'B' => {
                    let n = self.u32()? as usize;
                    let b = self.take(n, "bytes")?.to_vec();
                    self.push_node(Node::Bytes(b));
                }
                0x8e | 0x96 => {
                    let n = self.u64()?;
                    let n = self.len(n)?;
                    let b = self.take(n, "bytes")?.to_vec();
                    self.push_node(Node::Bytes(b));
                }
                b']' => self.push_node(Node::List(Vec::new())),
                b')' => self.push_node(Node::Tuple(Vec::new())),
                b'}' => self.push_node(Node::Dict(Vec::new())),
                0x8f => self.push_node(Node::Set(Vec::new())),
                b'l' => {
                    let items = self.pop_mark(op_pos)?;
                    self.push_node(Node::List(items));
                }
                b't' => {
                    let items = self.pop_mark(op_pos)?;
                    self.push_node(Node::Tuple(items));
                }
                0x91 => {
                    let items = self.pop_mark(op_pos)?;
                    self.push_node(Node::Set(items));
                }
                b'd' => {
                    let items = self.pop_mark(op_pos)?;
                    self.push_node(Node::Dict(Vec::new()));
                    let target = self.top(op_pos)?;
                    self.set_items(target, items, op_pos)?;
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    let floor = self.marks.last().copied().unwrap_or(0);
                    if self.stack.len() < floor + n {
                        return Err(self.err_at(op_pos, "stack underflow"));
                    }
                    let items = self.stack.split_off(self.stack.len() - n);
                    self.push_node(Node::Tuple(items));
                }
                b'a' => {
                    let item = self.pop(op_pos)?;
                    let target = self.top(op_pos)?;
                    self.append(target, vec![item], op_pos)?;
                }
                b'e' | 0x90 => {
                    let items = self.pop_mark(op_pos)?;
                    let target = self.top(op_pos)?;
                    self.append(target, items, op_pos)?;
                }
                b's' => {
                    let v = self.pop(op_pos)?;
                    let k = self.pop(op_pos)?;
                    let target = self.top(op_pos)?;
                    self.set_items(target, vec![k, v], op_pos)?;
                }
                b'u' => {
                    let items = self.pop_mark(op_pos)?;
                    let target = self.top(op_pos)?;
                    self.set_items(target, items, op_pos)?;
                }
                b'c' => {
                    let module = self.line()?.to_string();
                    let name = self.line()?.to_string();
                    self.push_node(Node::Global { module, name });
                }
                0x93 => {
                    let name = self.pop(op_pos)?;
                    let module = self.pop(op_pos)?;
                    let (Some(module), Some(name)) = (self.str_of(module), self.str_of(name))
                    else {
                        return Err(self.err_at(op_pos, "STACK_GLOBAL needs two strings"));
                    };
                    let (module, name) = (module.to_string(), name.to_string());
                    self.push_node(Node::Global { module, name });
                }
                b'R' => {
                    let args = self.pop(op_pos)?;
                    let callable = self.pop(op_pos)?;
                    self.reduce(callable, args, op_pos)?;
                }
                0x81 => {
                    let args = self.pop(op_pos)?;
                    let class = self.pop(op_pos)?;
                    self.push_node(Node::Object {
                        callable: class,
                        args,
                        state: None,
                    });
                }
                0x92 => {
                    let kwargs = self.pop(op_pos)?;
                    let args = self.pop(op_pos)?;
                    let class = self.pop(op_pos)?;
                    self.nodes.push(Node::Tuple(vec![args, kwargs]));
                    let both = Item::Ref(self.nodes.len() - 1);
                    self.push_node(Node::Object {
                        callable: class,
                        args: both,
                        state: None,
                    });
                }
                b'b' => {
                    let new_state = self.pop(op_pos)?;
                    let target = self.top(op_pos)?;
                    if let Item::Ref(i) = target
                        && matches!(self.nodes.get(i), Some(Node::Dict(_)))
                    {
                        self.dict_states.insert(i, new_state);
                    } else {
                        match self.node_mut(target, op_pos, "BUILD")? {
                            Node::Object { state, .. } => *state = Some(new_state),
                            _ => {
                                return Err(self.err_at(op_pos, "BUILD: target is not an object"));
                            }
                        }
                    }
                }
                0x94 => {
                    let key = self.memo.len() as u64;
                    self.memo_put(key, op_pos)?;
                }
                b'q' => {
                    let key = self.u8()? as u64;
                    self.memo_put(key, op_pos)?;
                }
                b'r' => {
                    let key = self.u32()? as u64;
                    self.memo_put(key, op_pos)?;
                }
                b'p' => {
                    let line = self.line()?;
                    let key = line
                        .parse()
                        .map_err(|_| self.err_at(op_pos, format!("bad PUT key {line:?}")))?;
                    self.memo_put(key, op_pos)?;
                }
                b'h' => {
                    let key = self.u8()? as u64;
                    self.memo_get(key, op_pos)?;
                }
                b'j' => {
                    let key = self.u32()? as u64;
                    self.memo_get(key, op_pos)?;
                }
                b'g' => {
                    let line = self.line()?;
                    let key = line
                        .parse()
                        .map_err(|_| self.err_at(op_pos, format!("bad GET key {line:?}")))?;
                    self.memo_get(key, op_pos)?;
                }
                b'Q' | b'P' => {
                    // A persistent id (e.g. a `torch.save` storage): kept, never loaded.
                    let pid = if op == b'Q' {
                        self.pop(op_pos)?
                    } else {
                        let id = self.line()?.to_string();
                        self.push_node(Node::Str(id));
                        self.pop(op_pos)?
                    };
                    let callable = self.push_global(PERSISTENT_LOAD.0, PERSISTENT_LOAD.1);
                    self.push_node(Node::Object {
                        callable,
                        args: pid,
                        state: None,
                    });
                }
                other => {
                    return Err(
                        self.err_at(op_pos, format!("unsupported pickle opcode 0x{other:02x}"))
                    );
                }
            }
        }
    }

    fn to_value(
        &self,
        item: Item,
        depth: usize,
        budget: &mut Budget,
    ) -> Result<Value, PickleError> {
        if depth > MAX_DEPTH {
            return Err(self.err_at(
                self.pos,
                format!("nesting deeper than {MAX_DEPTH} levels (or a self-referencing object)"),
            ));
        }
        let payload = match item {
            Item::Ref(i) => match &self.nodes[i] {
                Node::Str(s) => s.len(),
                Node::Bytes(b) => b.len(),
                Node::Global { module, name } => module.len() + name.len(),
                _ => 0,
            },
            _ => 0,
        };
        if !budget.take(std::mem::size_of::<Value>() + payload) {
            return Err(self.err_at(
                self.pos,
                format!(
                    "the decoded value would exceed {} MiB ({EXPANSION_PER_BYTE} bytes per byte \
                     of pickle + {} MiB): shared objects are referenced too often (a pickle bomb?)",
                    budget.limit >> 20,
                    EXPANSION_FLOOR >> 20
                ),
            ));
        }
        let seq = |v: &[Item], budget: &mut Budget| -> Result<Vec<Value>, PickleError> {
            v.iter()
                .map(|&i| self.to_value(i, depth + 1, budget))
                .collect()
        };
        Ok(match item {
            Item::None => Value::None,
            Item::Bool(b) => Value::Bool(b),
            Item::Int(i) => Value::Int(i),
            Item::Float(x) => Value::Float(x),
            Item::Ref(i) => match &self.nodes[i] {
                Node::Str(s) => Value::Str(s.clone()),
                Node::Bytes(b) => Value::Bytes(b.clone()),
                Node::List(v) => Value::List(seq(v, budget)?),
                Node::Tuple(v) => Value::Tuple(seq(v, budget)?),
                Node::Set(v) => Value::Set(seq(v, budget)?),
                Node::Dict(entries) => {
                    let dict = Value::Dict(dedup_keys(
                        entries
                            .iter()
                            .map(|&(k, v)| {
                                Ok((
                                    self.to_value(k, depth + 1, budget)?,
                                    self.to_value(v, depth + 1, budget)?,
                                ))
                            })
                            .collect::<Result<_, PickleError>>()?,
                    ));
                    match self.dict_states.get(&i) {
                        None => dict,
                        Some(&s) => Value::Object {
                            callable: Box::new(Value::Global {
                                module: "collections".into(),
                                name: "OrderedDict".into(),
                            }),
                            args: Box::new(Value::Tuple(vec![dict])),
                            state: Some(Box::new(self.to_value(s, depth + 1, budget)?)),
                        },
                    }
                }
                Node::Global { module, name } => Value::Global {
                    module: module.clone(),
                    name: name.clone(),
                },
                Node::Object {
                    callable,
                    args,
                    state,
                } => Value::Object {
                    callable: Box::new(self.to_value(*callable, depth + 1, budget)?),
                    args: Box::new(self.to_value(*args, depth + 1, budget)?),
                    state: match state {
                        Some(s) => Some(Box::new(self.to_value(*s, depth + 1, budget)?)),
                        None => None,
                    },
                },
            },
        })
    }
}

fn key_repr(k: &Value) -> Option<KeyRepr<'_>> {
    match k {
        Value::Int(i) => Some(KeyRepr::Int(*i)),
        Value::Bool(b) => Some(KeyRepr::Int(*b as i64)),
        Value::Str(s) => Some(KeyRepr::Str(s)),
        Value::None => Some(KeyRepr::None),
        _ => None,
    }
}

/// A hashable form of the keys Python compares by value here (ints, strs, bools, None).
#[derive(PartialEq, Eq, Hash)]
enum KeyRepr<'a> {
    Int(i64),
    Str(&'a str),
    None,
}

/// Python dict semantics for repeated keys: a later `d[k] = v` replaces the value but keeps the
/// first position. Keys other than ints, bools, strs and None are kept as they come.
fn dedup_keys(entries: Vec<(Value, Value)>) -> Vec<(Value, Value)> {
    let mut first: HashMap<KeyRepr<'_>, usize> = HashMap::new();
    let mut replace: Vec<(usize, usize)> = Vec::new();
    for (i, (k, _)) in entries.iter().enumerate() {
        if let Some(r) = key_repr(k) {
            match first.get(&r) {
                Some(&j) => replace.push((j, i)),
                None => {
                    first.insert(r, i);
                }
            }
        }
    }
    if replace.is_empty() {
        return entries;
    }
    drop(first);
    let mut slots: Vec<Option<(Value, Value)>> = entries.into_iter().map(Some).collect();
    for (j, i) in replace {
        if let Some((_, v)) = slots[i].take()
            && let Some(slot) = slots[j].as_mut()
        {
            slot.1 = v;
        }
    }
    slots.into_iter().flatten().collect()
}
