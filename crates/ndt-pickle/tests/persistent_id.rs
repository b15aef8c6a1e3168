//! Persistent ids (`BINPERSID` / `PERSID`, the tensor storages of a `torch.save` pickle) are
//! kept as `pickle.persistent_load(id)` objects, never loaded. The bytes are hand-assembled
//! from the opcode table of Python's `pickletools`.

use std::path::Path;

use ndt_pickle::{PERSISTENT_LOAD, PickleError, Value};

fn persistent(args: Value) -> Value {
    Value::Object {
        callable: Box::new(Value::Global {
            module: PERSISTENT_LOAD.0.into(),
            name: PERSISTENT_LOAD.1.into(),
        }),
        args: Box::new(args),
        state: None,
    }
}

#[test]
fn binpersid_keeps_the_id_tuple() -> Result<(), PickleError> {
    // PROTO 2, MARK, BINUNICODE "storage", BINUNICODE "0", TUPLE, BINPERSID, STOP.
    let b = b"\x80\x02(X\x07\x00\x00\x00storageX\x01\x00\x00\x000tQ.";
    let v = ndt_pickle::parse(b, Path::new("mem"))?;
    let id = Value::Tuple(vec![Value::Str("storage".into()), Value::Str("0".into())]);
    assert_eq!(v, persistent(id));
    Ok(())
}

#[test]
fn persid_keeps_the_id_line() -> Result<(), PickleError> {
    // PERSID "abc\n", STOP (protocol 0).
    let v = ndt_pickle::parse(b"Pabc\n.", Path::new("mem"))?;
    assert_eq!(v, persistent(Value::Str("abc".into())));
    Ok(())
}

#[test]
fn binpersid_on_an_empty_stack_is_an_error_naming_the_file() {
    let err = ndt_pickle::parse(b"\x80\x02Q.", Path::new("w.pkl")).map(drop);
    let msg = err.map_err(|e| e.to_string()).expect_err("an empty stack");
    assert!(msg.starts_with("w.pkl: pickle byte 2: "), "{msg}");
}
