//! A pickle interpreter for exactly what `torch.save(state_dict)` writes into `data.pkl`.
//!
//! Why not `candle_core::pickle` (0.11.1): it returns the entries of a dict built with
//! SETITEMS in reverse order (it pops key/value pairs off the end), merges the `_metadata`
//! attribute that BUILD sets into the dict's items, and drops entries it cannot rebuild with a
//! message on stderr instead of an error. A `state_dict` must come back in its true order, with
//! only its tensors, and a damaged file must give an error.
//!
//! Supported: the opcodes of protocols 0-5 that can describe plain data (no `INST`/`OBJ`,
//! no extension registry, no out-of-band buffers); `collections.OrderedDict`;
//! `torch._utils._rebuild_tensor_v2` / `_rebuild_tensor`, `_rebuild_parameter`,
//! `torch._tensor._rebuild_from_type_v2`; persistent ids
//! `('storage', torch.<T>Storage, key, location, numel)` with any location tag (`cpu`,
//! `cuda:0`, ...: the bytes are host memory either way). Any other callable becomes an opaque
//! object, which is an error only if it ends up as a `state_dict` value.
//!
//! Memo entries are snapshots, as in candle's reader; containers are reference-counted so that
//! fetching one repeatedly stays cheap, and nesting is capped so that a crafted file cannot
//! overflow the stack.

use std::rc::Rc;

use candle_core::DType;

/// One tensor of the `state_dict`: a view into storage `data/<storage_key>`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TensorRecord {
    pub name: String,
    pub dtype: DType,
    /// The record name under `<archive>/data/`.
    pub storage_key: String,
    /// The device the storage was saved from, e.g. `cpu` or `cuda:0`.
    pub location: String,
    /// Elements in the storage (not bytes).
    pub storage_numel: usize,
    /// Offset of the view into the storage, in elements.
    pub offset: usize,
    pub size: Vec<usize>,
    pub stride: Vec<usize>,
}

/// A malformed or unsupported `data.pkl`, with the byte offset of the opcode at fault.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("data.pkl byte {pos}: {msg}")]
pub struct PickleError {
    pub pos: usize,
    pub msg: String,
}

/// Deepest container nesting accepted; a `state_dict` needs 4.
const MAX_DEPTH: u32 = 256;

#[derive(Clone, Debug)]
struct Storage {
    dtype: DType,
    key: String,
    location: String,
    numel: usize,
}

#[derive(Clone, Debug)]
struct TensorView {
    storage: Rc<Storage>,
    offset: usize,
    size: Vec<usize>,
    stride: Vec<usize>,
}

#[derive(Clone, Debug)]
enum Value {
    None,
    Bool(bool),
    Int(i64),
    /// An integer that does not fit in i64 (only ever an error if used).
    BigInt,
    Float,
    Str(String),
    Bytes,
    Tuple(Rc<Vec<Value>>, u32),
    List(Rc<Vec<Value>>, u32),
    /// Items in insertion order. BUILD state (OrderedDict's `_metadata`) is not an item.
    Dict(Rc<Vec<(Value, Value)>>, u32),
    Global {
        module: String,
        name: String,
    },
    Storage(Rc<Storage>),
    Tensor(Rc<TensorView>),
    /// The result of calling anything else; kept only to describe it in errors.
    Object {
        what: String,
        depth: u32,
    },
}

impl Value {
    fn depth(&self) -> u32 {
        match self {
            Value::Tuple(_, d) | Value::List(_, d) | Value::Dict(_, d) => *d,
            Value::Object { depth, .. } => *depth,
            _ => 0,
        }
    }

    fn describe(&self) -> String {
        match self {
            Value::None => "None".into(),
            Value::Bool(b) => format!("bool {b}"),
            Value::Int(i) => format!("int {i}"),
            Value::BigInt => "a big int".into(),
            Value::Float => "a float".into(),
            Value::Str(s) => format!("str {s:?}"),
            Value::Bytes => "bytes".into(),
            Value::Tuple(t, _) => format!("a {}-tuple", t.len()),
            Value::List(l, _) => format!("a list of {}", l.len()),
            Value::Dict(d, _) => format!("a dict of {}", d.len()),
            Value::Global { module, name } => format!("{module}.{name}"),
            Value::Storage(_) => "a storage".into(),
            Value::Tensor(_) => "a tensor".into(),
            Value::Object { what, .. } => format!("a {what} object"),
        }
    }
}

fn seq_depth<'v>(items: impl IntoIterator<Item = &'v Value>) -> u32 {
    items.into_iter().map(Value::depth).max().unwrap_or(0) + 1
}

struct Machine<'a> {
    data: &'a [u8],
    pos: usize,
    /// Start of the opcode being executed, for error messages.
    op_pos: usize,
    stack: Vec<Value>,
    /// Stack heights of the open MARKs.
    marks: Vec<usize>,
    memo: Vec<Option<Value>>,
}

type R<T> = Result<T, PickleError>;

impl<'a> Machine<'a> {
    fn err<T>(&self, msg: impl Into<String>) -> R<T> {
        Err(PickleError {
            pos: self.op_pos,
            msg: msg.into(),
        })
    }

    fn take(&mut self, n: usize) -> R<&'a [u8]> {
        match self.pos.checked_add(n) {
            Some(end) if end <= self.data.len() => {
                let s = &self.data[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            _ => self.err(format!("truncated: the opcode needs {n} more bytes")),
        }
    }

    fn u8(&mut self) -> R<u8> {
        Ok(self.take(1)?[0])
    }

    fn le<const N: usize>(&mut self) -> R<[u8; N]> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }

    fn len_u32(&mut self) -> R<usize> {
        Ok(u32::from_le_bytes(self.le()?) as usize)
    }

    fn len_u64(&mut self) -> R<usize> {
        let n = u64::from_le_bytes(self.le()?);
        match usize::try_from(n) {
            Ok(n) => Ok(n),
            Err(_) => self.err(format!("length {n} too large")),
        }
    }

    fn line(&mut self) -> R<&'a str> {
        let rest = &self.data[self.pos..];
        let Some(nl) = rest.iter().position(|&b| b == b'\n') else {
            return self.err("truncated: unterminated text line");
        };
        let line = &rest[..nl];
        self.pos += nl + 1;
        match std::str::from_utf8(line) {
            Ok(s) => Ok(s.strip_suffix('\r').unwrap_or(s)),
            Err(_) => self.err("text line is not UTF-8"),
        }
    }

    fn utf8(&self, b: &[u8]) -> R<String> {
        match std::str::from_utf8(b) {
            Ok(s) => Ok(s.to_string()),
            Err(e) => self.err(format!("string is not UTF-8: {e}")),
        }
    }

    fn push(&mut self, v: Value) -> R<()> {
        if v.depth() > MAX_DEPTH {
            return self.err(format!("containers nested deeper than {MAX_DEPTH}"));
        }
        self.stack.push(v);
        Ok(())
    }

    fn pop(&mut self) -> R<Value> {
        if self.marks.last() == Some(&self.stack.len()) {
            return self.err("an opcode consumed a MARK");
        }
        match self.stack.pop() {
            Some(v) => Ok(v),
            None => self.err("stack underflow"),
        }
    }

    fn pop_mark(&mut self) -> R<Vec<Value>> {
        let Some(at) = self.marks.pop() else {
            return self.err("no MARK to pop to");
        };
        Ok(self.stack.split_off(at))
    }

    fn top(&mut self) -> R<&mut Value> {
        if self.marks.last() == Some(&self.stack.len()) {
            return self.err("expected a value, found a MARK");
        }
        let pos = self.op_pos;
        self.stack.last_mut().ok_or(PickleError {
            pos,
            msg: "stack underflow".into(),
        })
    }

    fn memo_put(&mut self, id: usize) -> R<()> {
        let v = self.top()?.clone();
        // Memo ids are small and dense in practice; a sparse huge id is refused rather than
        // allocating for it.
        if id > self.data.len() + 16 {
            return self.err(format!("memo id {id} out of range"));
        }
        if self.memo.len() <= id {
            self.memo.resize(id + 1, None);
        }
        self.memo[id] = Some(v);
        Ok(())
    }

    fn memo_get(&mut self, id: usize) -> R<()> {
        match self.memo.get(id).cloned().flatten() {
            Some(v) => self.push(v),
            None => self.err(format!("memo id {id} was never stored")),
        }
    }

    fn tuple(&mut self, items: Vec<Value>) -> R<()> {
        let d = seq_depth(&items);
        self.push(Value::Tuple(Rc::new(items), d))
    }

    fn extend_list(&mut self, items: Vec<Value>) -> R<()> {
        let pos = self.op_pos;
        match self.top()? {
            Value::List(l, d) => {
                *d = (*d).max(seq_depth(&items));
                Rc::make_mut(l).extend(items);
                if *d > MAX_DEPTH {
                    return Err(PickleError {
                        pos,
                        msg: format!("containers nested deeper than {MAX_DEPTH}"),
                    });
                }
                Ok(())
            }
            // Appending to something else (a custom list subclass) is not data we need.
            other => Err(PickleError {
                pos,
                msg: format!("APPEND to {}", other.describe()),
            }),
        }
    }

    fn set_items(&mut self, flat: Vec<Value>) -> R<()> {
        if !flat.len().is_multiple_of(2) {
            return self.err("SETITEMS with an odd number of values");
        }
        let pos = self.op_pos;
        let pairs = pairs(flat);
        match self.top()? {
            Value::Dict(d, depth) => {
                *depth = (*depth).max(seq_depth(pairs.iter().flat_map(|(k, v)| [k, v])));
                Rc::make_mut(d).extend(pairs);
                if *depth > MAX_DEPTH {
                    return Err(PickleError {
                        pos,
                        msg: format!("containers nested deeper than {MAX_DEPTH}"),
                    });
                }
                Ok(())
            }
            other => Err(PickleError {
                pos,
                msg: format!("SETITEM on {}", other.describe()),
            }),
        }
    }

    fn int_arg(&self, v: &Value, what: &str) -> R<usize> {
        match v {
            Value::Int(i) if *i >= 0 => Ok(*i as usize),
            Value::Bool(b) => Ok(*b as usize),
            other => self.err(format!(
                "{what}: expected a non-negative int, found {}",
                other.describe()
            )),
        }
    }

    fn int_tuple(&self, v: &Value, what: &str) -> R<Vec<usize>> {
        match v {
            Value::Tuple(t, _) => t.iter().map(|x| self.int_arg(x, what)).collect(),
            other => self.err(format!(
                "{what}: expected a tuple, found {}",
                other.describe()
            )),
        }
    }

    /// `BINPERSID`: torch's storage reference.
    fn persistent_load(&self, pid: Value) -> R<Value> {
        let Value::Tuple(t, _) = &pid else {
            return self.err(format!("persistent id is {}, not a tuple", pid.describe()));
        };
        match t.as_slice() {
            [Value::Str(tag), Value::Global { module, name }, key, Value::Str(location), numel]
                if tag == "storage" =>
            {
                let dtype = storage_dtype(module, name).ok_or_else(|| PickleError {
                    pos: self.op_pos,
                    msg: format!("unsupported storage type {module}.{name}"),
                })?;
                let key = match key {
                    Value::Str(s) => s.clone(),
                    Value::Int(i) => i.to_string(),
                    other => return self.err(format!("storage key is {}", other.describe())),
                };
                let numel = self.int_arg(numel, "storage numel")?;
                Ok(Value::Storage(Rc::new(Storage {
                    dtype,
                    key,
                    location: location.clone(),
                    numel,
                })))
            }
            _ => self.err(format!(
                "persistent id is not ('storage', type, key, location, numel): {}",
                t.iter().map(Value::describe).collect::<Vec<_>>().join(", ")
            )),
        }
    }

    fn rebuild_tensor(&self, args: &[Value]) -> R<Value> {
        if args.len() < 4 {
            return self.err(format!(
                "_rebuild_tensor needs at least 4 arguments, got {}",
                args.len()
            ));
        }
        let Value::Storage(storage) = &args[0] else {
            return self.err(format!("_rebuild_tensor storage is {}", args[0].describe()));
        };
        let offset = self.int_arg(&args[1], "storage offset")?;
        let size = self.int_tuple(&args[2], "size")?;
        let stride = self.int_tuple(&args[3], "stride")?;
        if size.len() != stride.len() {
            return self.err(format!(
                "size has {} dims but stride {}",
                size.len(),
                stride.len()
            ));
        }
        Ok(Value::Tensor(Rc::new(TensorView {
            storage: storage.clone(),
            offset,
            size,
            stride,
        })))
    }

    /// REDUCE / NEWOBJ: the few callables a state_dict uses; anything else is opaque.
    fn call(&self, callable: Value, args: Value) -> R<Value> {
        let Value::Global { module, name } = &callable else {
            return Ok(Value::Object {
                what: format!("call of {}", callable.describe()),
                depth: callable.depth() + 1,
            });
        };
        let argv: Rc<Vec<Value>> = match &args {
            Value::Tuple(t, _) => t.clone(),
            other => {
                return self.err(format!(
                    "{module}.{name} called with {}, not a tuple",
                    other.describe()
                ))
            }
        };
        match (module.as_str(), name.as_str()) {
            ("collections", "OrderedDict") if argv.is_empty() => {
                Ok(Value::Dict(Rc::new(Vec::new()), 1))
            }
            ("torch._utils", "_rebuild_tensor_v2") | ("torch._utils", "_rebuild_tensor") => {
                self.rebuild_tensor(&argv)
            }
            ("torch._utils", "_rebuild_parameter")
            | ("torch._utils", "_rebuild_parameter_with_state") => match argv.first() {
                Some(t @ Value::Tensor(_)) => Ok(t.clone()),
                _ => self.err("_rebuild_parameter without a tensor"),
            },
            // (func, new_type, args, state): the tensor subclass is irrelevant to the data.
            ("torch._tensor", "_rebuild_from_type_v2") if argv.len() >= 3 => {
                self.call(argv[0].clone(), argv[2].clone())
            }
            _ => Ok(Value::Object {
                what: format!("{module}.{name}"),
                depth: args.depth() + 1,
            }),
        }
    }

    /// Run to STOP and return the pickled object.
    fn run(&mut self) -> R<Value> {
        loop {
            self.op_pos = self.pos;
            if self.pos >= self.data.len() {
                return self.err("truncated: no STOP opcode");
            }
            let op = self.u8()?;
            match op {
                0x80 => {
                    let proto = self.u8()?;
                    if proto > 5 {
                        return self.err(format!("pickle protocol {proto} is not supported"));
                    }
                }
                0x95 => {
                    self.take(8)?; // FRAME: only a hint for buffered readers
                }
                b'.' => {
                    let v = self.pop()?;
                    return Ok(v);
                }
                b'(' => self.marks.push(self.stack.len()),
                b'0' => {
                    if self.marks.last() == Some(&self.stack.len()) {
                        self.marks.pop();
                    } else {
                        self.pop()?;
                    }
                }
                b'1' => {
                    self.pop_mark()?;
                }
                b'2' => {
                    let v = self.top()?.clone();
                    self.push(v)?;
                }
                b'N' => self.push(Value::None)?,
                0x88 => self.push(Value::Bool(true))?,
                0x89 => self.push(Value::Bool(false))?,
                b'J' => {
                    let v = i32::from_le_bytes(self.le()?);
                    self.push(Value::Int(v.into()))?
                }
                b'K' => {
                    let v = self.u8()?;
                    self.push(Value::Int(v.into()))?
                }
                b'M' => {
                    let v = u16::from_le_bytes(self.le()?);
                    self.push(Value::Int(v.into()))?
                }
                0x8a | 0x8b => {
                    let n = if op == 0x8a {
                        self.u8()? as usize
                    } else {
                        self.len_u32()?
                    };
                    let b = self.take(n)?;
                    self.push(long_le(b))?
                }
                b'I' | b'L' => {
                    let line = self.line()?;
                    let t = line.trim_end_matches('L');
                    let v = match t {
                        "00" => Value::Bool(false),
                        "01" => Value::Bool(true),
                        _ => t.parse::<i64>().map(Value::Int).unwrap_or(Value::BigInt),
                    };
                    self.push(v)?
                }
                b'G' => {
                    self.take(8)?;
                    self.push(Value::Float)?
                }
                b'F' => {
                    self.line()?;
                    self.push(Value::Float)?
                }
                b'X' | 0x8c | 0x8d => {
                    let n = match op {
                        b'X' => self.len_u32()?,
                        0x8c => self.u8()? as usize,
                        _ => self.len_u64()?,
                    };
                    let b = self.take(n)?;
                    let s = self.utf8(b)?;
                    self.push(Value::Str(s))?
                }
                // Python 2 byte strings: torch's own keys are always str, but accept ASCII.
                b'T' | b'U' => {
                    let n = if op == b'T' {
                        self.len_u32()?
                    } else {
                        self.u8()? as usize
                    };
                    let b = self.take(n)?;
                    let s = self.utf8(b)?;
                    self.push(Value::Str(s))?
                }
                b'B' | b'C' | 0x8e | 0x96 => {
                    let n = match op {
                        b'B' => self.len_u32()?,
                        b'C' => self.u8()? as usize,
                        _ => self.len_u64()?,
                    };
                    self.take(n)?;
                    self.push(Value::Bytes)?
                }
                b'V' => {
                    let s = self.line()?.to_string();
                    self.push(Value::Str(s))?
                }
                b')' => self.tuple(Vec::new())?,
                b't' => {
                    let items = self.pop_mark()?;
                    self.tuple(items)?
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    let mut items = Vec::with_capacity(n);
                    for _ in 0..n {
                        items.push(self.pop()?);
                    }
                    items.reverse();
                    self.tuple(items)?
                }
                b']' => self.push(Value::List(Rc::new(Vec::new()), 1))?,
                b'l' => {
                    let items = self.pop_mark()?;
                    let d = seq_depth(&items);
                    self.push(Value::List(Rc::new(items), d))?
                }
                b'a' => {
                    let v = self.pop()?;
                    self.extend_list(vec![v])?
                }
                b'e' => {
                    let items = self.pop_mark()?;
                    self.extend_list(items)?
                }
                b'}' => self.push(Value::Dict(Rc::new(Vec::new()), 1))?,
                b'd' => {
                    let flat = self.pop_mark()?;
                    if !flat.len().is_multiple_of(2) {
                        return self.err("DICT with an odd number of values");
                    }
                    let p = pairs(flat);
                    let d = seq_depth(p.iter().flat_map(|(k, v)| [k, v]));
                    self.push(Value::Dict(Rc::new(p), d))?
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    self.set_items(vec![k, v])?
                }
                b'u' => {
                    let flat = self.pop_mark()?;
                    self.set_items(flat)?
                }
                b'c' => {
                    let module = self.line()?.to_string();
                    let name = self.line()?.to_string();
                    self.push(Value::Global { module, name })?
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    match (module, name) {
                        (Value::Str(module), Value::Str(name)) => {
                            self.push(Value::Global { module, name })?
                        }
                        _ => return self.err("STACK_GLOBAL needs two strings"),
                    }
                }
                b'R' | 0x81 => {
                    let args = self.pop()?;
                    let callable = self.pop()?;
                    let v = self.call(callable, args)?;
                    self.push(v)?
                }
                b'b' => {
                    // BUILD sets attributes (for OrderedDict, `_metadata`), never items.
                    self.pop()?;
                    self.top()?;
                }
                b'Q' => {
                    let pid = self.pop()?;
                    let v = self.persistent_load(pid)?;
                    self.push(v)?
                }
                b'q' => {
                    let id = self.u8()? as usize;
                    self.memo_put(id)?
                }
                b'r' => {
                    let id = self.len_u32()?;
                    self.memo_put(id)?
                }
                b'p' => {
                    let line = self.line()?;
                    match line.parse::<usize>() {
                        Ok(id) => self.memo_put(id)?,
                        Err(_) => return self.err(format!("PUT with a bad id {line:?}")),
                    }
                }
                0x94 => {
                    let id = self.memo.len();
                    self.memo_put(id)?
                }
                b'h' => {
                    let id = self.u8()? as usize;
                    self.memo_get(id)?
                }
                b'j' => {
                    let id = self.len_u32()?;
                    self.memo_get(id)?
                }
                b'g' => {
                    let line = self.line()?;
                    match line.parse::<usize>() {
                        Ok(id) => self.memo_get(id)?,
                        Err(_) => return self.err(format!("GET with a bad id {line:?}")),
                    }
                }
                other => return self.err(format!("unsupported pickle opcode {other:#04x}")),
            }
        }
    }
}

fn pairs(flat: Vec<Value>) -> Vec<(Value, Value)> {
    let mut out = Vec::with_capacity(flat.len() / 2);
    let mut it = flat.into_iter();
    while let (Some(k), Some(v)) = (it.next(), it.next()) {
        out.push((k, v));
    }
    out
}

/// LONG1 / LONG4: little-endian two's complement.
fn long_le(b: &[u8]) -> Value {
    if b.is_empty() {
        return Value::Int(0);
    }
    if b.len() > 8 {
        return Value::BigInt;
    }
    let neg = b[b.len() - 1] & 0x80 != 0;
    let mut a = if neg { [0xffu8; 8] } else { [0u8; 8] };
    a[..b.len()].copy_from_slice(b);
    Value::Int(i64::from_le_bytes(a))
}

/// `torch.FloatStorage` and friends. candle has no bool or int8 dtype, so those are refused.
fn storage_dtype(module: &str, name: &str) -> Option<DType> {
    if module != "torch" {
        return None;
    }
    Some(match name {
        "FloatStorage" => DType::F32,
        "DoubleStorage" => DType::F64,
        "HalfStorage" => DType::F16,
        "BFloat16Storage" => DType::BF16,
        "LongStorage" => DType::I64,
        "IntStorage" => DType::I32,
        "ShortStorage" => DType::I16,
        "ByteStorage" => DType::U8,
        _ => return None,
    })
}

/// The storage class `torch.save` names for `dtype` (the inverse of [`storage_dtype`]), or None
/// for a dtype PyTorch has no typed storage for (`u32`, the 8-bit and smaller floats).
pub fn storage_class(dtype: DType) -> Option<&'static str> {
    Some(match dtype {
        DType::F32 => "FloatStorage",
        DType::F64 => "DoubleStorage",
        DType::F16 => "HalfStorage",
        DType::BF16 => "BFloat16Storage",
        DType::I64 => "LongStorage",
        DType::I32 => "IntStorage",
        DType::I16 => "ShortStorage",
        DType::U8 => "ByteStorage",
        _ => return None,
    })
}

/// The writing side: protocol-2 opcodes emitted the way CPython's pickler emits them for
/// `torch.save`, memo numbering included, so that a `data.pkl` written here is byte for byte
/// what PyTorch writes for the same state dict (less its `_metadata`, which a [`TensorRecord`]
/// list does not carry).
struct Pickler {
    out: Vec<u8>,
    memo: u32,
}

impl Pickler {
    /// BINPUT / LONG_BINPUT of the value just written; returns its memo id.
    fn put(&mut self) -> u32 {
        let id = self.memo;
        match u8::try_from(id) {
            Ok(b) => self.out.extend_from_slice(&[b'q', b]),
            Err(_) => {
                self.out.push(b'r');
                self.out.extend_from_slice(&id.to_le_bytes());
            }
        }
        self.memo += 1;
        id
    }

    /// BINGET / LONG_BINGET.
    fn get(&mut self, id: u32) {
        match u8::try_from(id) {
            Ok(b) => self.out.extend_from_slice(&[b'h', b]),
            Err(_) => {
                self.out.push(b'j');
                self.out.extend_from_slice(&id.to_le_bytes());
            }
        }
    }

    /// BINUNICODE, memoised.
    fn str(&mut self, s: &str) -> u32 {
        self.out.push(b'X');
        // A key longer than 4 GiB cannot occur: a state_dict key is a module path.
        self.out
            .extend_from_slice(&u32::try_from(s.len()).unwrap_or(u32::MAX).to_le_bytes());
        self.out.extend_from_slice(s.as_bytes());
        self.put()
    }

    /// The memoised value `cache` holds, else `write` it and remember its memo id.
    fn cached(&mut self, cache: &mut Option<u32>, write: impl FnOnce(&mut Self) -> u32) {
        match *cache {
            Some(id) => self.get(id),
            None => *cache = Some(write(self)),
        }
    }

    /// GLOBAL, memoised.
    fn global(&mut self, module: &str, name: &str) -> u32 {
        self.out.push(b'c');
        self.out
            .extend_from_slice(format!("{module}\n{name}\n").as_bytes());
        self.put()
    }

    /// BININT1 / BININT2 / BININT / LONG1, as CPython chooses for a non-negative int.
    fn int(&mut self, v: usize) {
        let v = v as u64;
        if v <= 0xff {
            self.out.extend_from_slice(&[b'K', v as u8]);
        } else if v <= 0xffff {
            self.out.push(b'M');
            self.out.extend_from_slice(&(v as u16).to_le_bytes());
        } else if v <= 0x7fff_ffff {
            self.out.push(b'J');
            self.out.extend_from_slice(&(v as u32).to_le_bytes());
        } else {
            // encode_long: the shortest two's complement, so a sign byte when the top bit is set.
            let n = (64 - v.leading_zeros() as usize) / 8 + 1;
            self.out.extend_from_slice(&[0x8a, n as u8]);
            self.out
                .extend_from_slice(&u128::from(v).to_le_bytes()[..n]);
        }
    }

    /// A tuple of ints: EMPTY_TUPLE (not memoised), TUPLE1-3, or MARK ... TUPLE.
    fn int_tuple(&mut self, items: &[usize]) {
        match items.len() {
            0 => self.out.push(b')'),
            n @ 1..=3 => {
                for &v in items {
                    self.int(v);
                }
                self.out.push(0x84 + n as u8);
                self.put();
            }
            _ => {
                self.out.push(b'(');
                for &v in items {
                    self.int(v);
                }
                self.out.push(b't');
                self.put();
            }
        }
    }
}

/// Encode a `state_dict` as `torch.save` writes `data.pkl` (pickle protocol 2): an
/// `OrderedDict` of `key -> torch._utils._rebuild_tensor_v2(persistent_load(('storage',
/// torch.<T>Storage, storage_key, location, numel)), offset, size, stride, False,
/// OrderedDict())`, items in `records` order and in SETITEMS batches of 1000 as CPython does.
/// No `_metadata` attribute is written (`load_state_dict` then treats every module as version
/// 1, which changes nothing for a state dict that has its `num_batches_tracked`).
/// [`read_state_dict`] of the result gives `records` back.
pub fn write_state_dict(records: &[TensorRecord]) -> Result<Vec<u8>, String> {
    const BATCH: usize = 1000;
    let mut p = Pickler {
        out: vec![0x80, 2],
        memo: 0,
    };
    let ordered_dict = p.global("collections", "OrderedDict");
    p.out.extend_from_slice(b")R");
    p.put();
    let mut rebuild = None;
    let mut storage_tag = None;
    let mut classes: Vec<(&'static str, u32)> = Vec::new();
    let mut locations: Vec<(&str, u32)> = Vec::new();
    for batch in records.chunks(BATCH) {
        if batch.len() > 1 {
            p.out.push(b'(');
        }
        for r in batch {
            let class = storage_class(r.dtype).ok_or_else(|| {
                format!(
                    "tensor {}: PyTorch has no storage type for {:?}",
                    r.name, r.dtype
                )
            })?;
            if r.size.len() != r.stride.len() {
                return Err(format!(
                    "tensor {}: size has {} dims but stride {}",
                    r.name,
                    r.size.len(),
                    r.stride.len()
                ));
            }
            p.str(&r.name);
            p.cached(&mut rebuild, |p| {
                p.global("torch._utils", "_rebuild_tensor_v2")
            });
            p.out.extend_from_slice(b"((");
            p.cached(&mut storage_tag, |p| p.str("storage"));
            match classes.iter().find(|(c, _)| *c == class) {
                Some(&(_, id)) => p.get(id),
                None => {
                    let id = p.global("torch", class);
                    classes.push((class, id));
                }
            }
            p.str(&r.storage_key);
            match locations.iter().find(|(l, _)| *l == r.location) {
                Some(&(_, id)) => p.get(id),
                None => {
                    let id = p.str(&r.location);
                    locations.push((&r.location, id));
                }
            }
            p.int(r.storage_numel);
            p.out.push(b't');
            p.put();
            p.out.push(b'Q');
            p.int(r.offset);
            p.int_tuple(&r.size);
            p.int_tuple(&r.stride);
            p.out.push(0x89); // requires_grad=False
            p.get(ordered_dict); // backward_hooks=OrderedDict()
            p.out.extend_from_slice(b")R");
            p.put();
            p.out.push(b't');
            p.put();
            p.out.push(b'R');
            p.put();
        }
        p.out.push(if batch.len() > 1 { b'u' } else { b's' });
    }
    p.out.push(b'.');
    Ok(p.out)
}

/// Interpret `data.pkl` as a `state_dict`: the tensors in their true order.
pub fn read_state_dict(pkl: &[u8]) -> Result<Vec<TensorRecord>, PickleError> {
    let mut m = Machine {
        data: pkl,
        pos: 0,
        op_pos: 0,
        stack: Vec::new(),
        marks: Vec::new(),
        memo: Vec::new(),
    };
    let top = m.run()?;
    let Value::Dict(items, _) = top else {
        return Err(PickleError {
            pos: 0,
            msg: format!(
                "the pickle holds {}, not a state_dict (an OrderedDict of tensors)",
                top.describe()
            ),
        });
    };
    let mut out = Vec::with_capacity(items.len());
    for (k, v) in items.iter() {
        let Value::Str(name) = k else {
            return Err(PickleError {
                pos: 0,
                msg: format!("state_dict key is {}, not a str", k.describe()),
            });
        };
        let Value::Tensor(t) = v else {
            return Err(PickleError {
                pos: 0,
                msg: format!(
                    "key {name} holds {}, not a tensor: not a plain state_dict (a nested checkpoint such as \
                     {{'model': state_dict}} is not supported)",
                    v.describe()
                ),
            });
        };
        out.push(TensorRecord {
            name: name.clone(),
            dtype: t.storage.dtype,
            storage_key: t.storage.key.clone(),
            location: t.storage.location.clone(),
            storage_numel: t.storage.numel,
            offset: t.offset,
            size: t.size.clone(),
            stride: t.stride.clone(),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tiny pickle builder for the opcodes torch.save uses.
    struct P(Vec<u8>);
    impl P {
        fn new() -> Self {
            P(vec![0x80, 2])
        }
        fn op(mut self, b: &[u8]) -> Self {
            self.0.extend_from_slice(b);
            self
        }
        fn s(mut self, s: &str) -> Self {
            self.0.push(b'X');
            self.0.extend_from_slice(&(s.len() as u32).to_le_bytes());
            self.0.extend_from_slice(s.as_bytes());
            self
        }
        fn global(self, m: &str, n: &str) -> Self {
            self.op(format!("c{m}\n{n}\n").as_bytes())
        }
        fn int(self, v: u8) -> Self {
            self.op(&[b'K', v])
        }
        /// `_rebuild_tensor_v2(('storage', torch.<ty>, key, loc, numel), off, size, stride, False, OrderedDict())`
        fn tensor(
            self,
            ty: &str,
            key: &str,
            loc: &str,
            numel: u8,
            size: &[u8],
            stride: &[u8],
        ) -> Self {
            let mut p = self
                .global("torch._utils", "_rebuild_tensor_v2")
                .op(b"((")
                .s("storage")
                .global("torch", ty)
                .s(key)
                .s(loc)
                .int(numel)
                .op(b"tQ")
                .int(0);
            p = p.op(b"(");
            for &d in size {
                p = p.int(d);
            }
            p = p.op(b"t(");
            for &d in stride {
                p = p.int(d);
            }
            p.op(b"t\x89")
                .global("collections", "OrderedDict")
                .op(b")Rt")
                .op(b"R")
        }
    }

    fn two_tensor_state_dict(loc: &str) -> Vec<u8> {
        P::new()
            .global("collections", "OrderedDict")
            .op(b")Rq\x01(")
            .s("z.weight")
            .tensor("FloatStorage", "0", loc, 6, &[2, 3], &[3, 1])
            .s("a.num_batches_tracked")
            .tensor("LongStorage", "1", loc, 1, &[], &[])
            .op(b"u")
            // BUILD with {'_metadata': OrderedDict([('', {'version': 1})])}
            .op(b"}")
            .s("_metadata")
            .global("collections", "OrderedDict")
            .op(b")R(")
            .s("")
            .op(b"}")
            .s("version")
            .int(1)
            .op(b"susb.")
            .0
    }

    #[test]
    fn reads_order_dtypes_locations_and_zero_d_tensors() {
        for loc in ["cpu", "cuda:0", "cuda:12"] {
            let recs = read_state_dict(&two_tensor_state_dict(loc)).unwrap();
            assert_eq!(recs.len(), 2, "_metadata is an attribute, not an item");
            // Insertion order, not sorted and not reversed.
            assert_eq!(recs[0].name, "z.weight");
            assert_eq!(
                (recs[0].dtype, &recs[0].size[..], &recs[0].stride[..]),
                (DType::F32, &[2, 3][..], &[3, 1][..])
            );
            assert_eq!(recs[0].storage_numel, 6);
            assert_eq!(recs[1].name, "a.num_batches_tracked");
            assert_eq!((recs[1].dtype, recs[1].size.len()), (DType::I64, 0));
            assert_eq!(recs[1].storage_key, "1");
            assert!(recs.iter().all(|r| r.location == loc));
        }
    }

    #[test]
    fn memoised_values_are_reused() {
        // 'cpu' stored once and fetched with BINGET, as torch writes it.
        let p = P::new()
            .global("collections", "OrderedDict")
            .op(b")R(")
            .s("a")
            .global("torch._utils", "_rebuild_tensor_v2")
            .op(b"q\x03((")
            .s("storage")
            .global("torch", "FloatStorage")
            .op(b"q\x05")
            .s("0")
            .s("cpu")
            .op(b"q\x07")
            .int(1)
            .op(b"tQK\x00))\x89NtR")
            .s("b")
            .op(b"h\x03((")
            .s("storage")
            .op(b"h\x05")
            .s("1")
            .op(b"h\x07")
            .int(1)
            .op(b"tQK\x00))\x89NtRu.")
            .0;
        let recs = read_state_dict(&p).unwrap();
        assert_eq!(
            recs.iter()
                .map(|r| (r.name.as_str(), r.location.as_str()))
                .collect::<Vec<_>>(),
            [("a", "cpu"), ("b", "cpu")]
        );
    }

    #[test]
    fn errors_point_at_the_problem() {
        let good = two_tensor_state_dict("cpu");
        let e = read_state_dict(&good[..good.len() - 1]).unwrap_err();
        assert!(e.msg.contains("no STOP"), "{e}");
        let e = read_state_dict(&good[..40]).unwrap_err();
        assert!(e.msg.contains("truncated"), "{e}");
        let e = read_state_dict(&[0x80, 2, 0xff]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "data.pkl byte 2: unsupported pickle opcode 0xff"
        );
        let e = read_state_dict(&[0x80, 2, b'K', 3, b'.']).unwrap_err();
        assert!(e.msg.contains("int 3, not a state_dict"), "{e}");
        let e = read_state_dict(&[0x80, 2, b'.']).unwrap_err();
        assert!(e.msg.contains("underflow"), "{e}");
        // {'model': {}} : a nested checkpoint.
        let nested = P::new().op(b"}").s("model").op(b"}s.").0;
        let e = read_state_dict(&nested).unwrap_err();
        assert!(
            e.msg.contains("key model holds a dict of 0, not a tensor"),
            "{e}"
        );
        // An unknown storage type.
        let bad = P::new()
            .global("collections", "OrderedDict")
            .op(b")R")
            .s("t")
            .tensor("BoolStorage", "0", "cpu", 1, &[1], &[1])
            .op(b"s.")
            .0;
        let e = read_state_dict(&bad).unwrap_err();
        assert!(
            e.msg.contains("unsupported storage type torch.BoolStorage"),
            "{e}"
        );
        // Deep nesting is refused, not a stack overflow.
        let mut deep = vec![0x80, 2, b')'];
        deep.extend(std::iter::repeat_n(0x85u8, 100_000));
        deep.push(b'.');
        let e = read_state_dict(&deep).unwrap_err();
        assert!(e.msg.contains("nested deeper"), "{e}");
    }

    fn record(
        i: usize,
        dtype: DType,
        size: &[usize],
        stride: &[usize],
        numel: usize,
    ) -> TensorRecord {
        TensorRecord {
            name: format!("m{i}.w"),
            dtype,
            storage_key: i.to_string(),
            // A location first met after memo id 255 is fetched again with LONG_BINGET.
            location: match i {
                _ if i % 7 == 3 => "cuda:1".into(),
                _ if i >= 1500 && i.is_multiple_of(100) => "cuda:7".into(),
                _ => "cpu".into(),
            },
            storage_numel: numel,
            offset: i % 5,
            size: size.to_vec(),
            stride: stride.to_vec(),
        }
    }

    #[test]
    fn storage_classes_invert_storage_dtypes() {
        for dtype in [
            DType::U8,
            DType::U32,
            DType::I16,
            DType::I32,
            DType::I64,
            DType::BF16,
            DType::F16,
            DType::F32,
            DType::F64,
            DType::F8E4M3,
        ] {
            match storage_class(dtype) {
                Some(class) => assert_eq!(storage_dtype("torch", class), Some(dtype)),
                None => assert!(matches!(dtype, DType::U32 | DType::F8E4M3)),
            }
        }
    }

    #[test]
    fn written_state_dicts_read_back() {
        // Every size of int (BININT1/2, BININT, LONG1), 0-d to 5-d views, several dtypes and
        // locations, and enough entries for LONG_BINPUT/LONG_BINGET and two SETITEMS batches
        // with a single SETITEM after them.
        let mut recs = vec![
            record(0, DType::F32, &[], &[], 1),
            record(1, DType::I64, &[], &[], 1),
            record(2, DType::F64, &[3], &[1], 3),
            record(3, DType::F16, &[300, 2], &[2, 1], 600),
            record(4, DType::BF16, &[70_000, 1, 1], &[1, 1, 1], 70_000),
            record(5, DType::U8, &[2, 3, 4, 5], &[60, 20, 5, 1], 120),
            record(
                6,
                DType::I32,
                &[1, 1, 1, 1, 3_000_000_000],
                &[0, 0, 0, 0, 1],
                3_000_000_000,
            ),
            record(7, DType::I16, &[2, 0], &[1, 1], 0),
            record(8, DType::F32, &[5, 4], &[1, 5], 20),
        ];
        for n in [0, 1, 2, 999, 1000, 2001] {
            let mut many = recs.clone();
            many.extend((9..n).map(|i| record(i, DType::F32, &[i], &[1], i)));
            many.truncate(n);
            let pkl = write_state_dict(&many).unwrap();
            assert_eq!(&pkl[..2], &[0x80, 2]);
            assert_eq!(read_state_dict(&pkl).unwrap(), many, "{n} entries");
            // SETITEM after the last full batch of 1000 when one entry is left over.
            let tail = match n {
                0 => b"R\x01.".as_slice(),
                1 | 2001 => b"Rs.".as_slice(),
                _ => b"Ru.".as_slice(),
            };
            let end = &pkl[pkl.len() - 2..];
            assert_eq!(end, &tail[tail.len() - 2..], "{n} entries");
        }
        recs[0].dtype = DType::U32;
        let e = write_state_dict(&recs).unwrap_err();
        assert!(e.contains("m0.w") && e.contains("U32"), "{e}");
    }

    #[test]
    fn long_integers_decode_twos_complement() {
        assert!(matches!(long_le(&[]), Value::Int(0)));
        assert!(matches!(long_le(&[0x98, 0xa0]), Value::Int(-24424)));
        assert!(matches!(long_le(&[0x98, 0xa0, 0x00]), Value::Int(41112)));
        assert!(matches!(long_le(&[0; 9]), Value::BigInt));
    }
}
