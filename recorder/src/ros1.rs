//! ROS 1 message definitions (`ros1msg`) of the wire types, generated from the contract's field
//! table ([`protocol::schema::types`]).
//!
//! A ROS 1 message is its fields in order, little-endian, with no padding, fixed-size arrays
//! without a length prefix. Every cascade sample is a `#[repr(C)]` struct of `u64`, `u32` and
//! `f64` fields (and fixed arrays of them) laid out without padding (`protocol::Plain`), so its
//! wire bytes *are* its ROS 1 serialisation: the recorder stores the exact bytes that travelled
//! (bit for bit, NaN included) and Foxglove and PlotJuggler decode them by field name from
//! these definitions. Tests check both directions on every type.

use protocol::schema::{TypeDoc, types};

/// The ROS 1 package name the types are declared in (`cascade/PlantSample`).
pub const PACKAGE: &str = "cascade";

/// ROS 1 name of a primitive Rust field type.
fn primitive(rust: &str) -> Option<&'static str> {
    Some(match rust {
        "f64" => "float64",
        "u64" => "uint64",
        "u32" => "uint32",
        _ => return None,
    })
}

/// ROS 1 type of a field: `float64`, `float64[3]`, `cascade/Header`.
fn field_type(rust: &str) -> Result<String, String> {
    if let Some(p) = primitive(rust) {
        return Ok(p.to_string());
    }
    if let Some(inner) = rust.strip_prefix('[').and_then(|r| r.strip_suffix(']')) {
        let (elem, n) = inner
            .split_once(';')
            .ok_or_else(|| format!("array type {rust} without a length"))?;
        let p = primitive(elem.trim()).ok_or_else(|| format!("array of {elem} in {rust}"))?;
        return Ok(format!("{p}[{}]", n.trim()));
    }
    if types().iter().any(|t| t.name == rust) {
        return Ok(format!("{PACKAGE}/{rust}"));
    }
    Err(format!("no ROS 1 type for {rust}"))
}

/// The fields of one type, one `type name` line each, with the unit as a comment.
fn fields(t: &TypeDoc) -> String {
    let mut s = String::new();
    for f in &t.fields {
        let ty = field_type(f.ty).expect("every wire field type maps (tested)");
        s += &ty;
        s += " ";
        s += f.name;
        if !f.unit.is_empty() {
            s += "  # ";
            s += f.unit;
        }
        s += "\n";
    }
    s
}

/// The table entry of wire type `name` (`PlantSample`).
pub fn type_doc(name: &str) -> Option<TypeDoc> {
    types().into_iter().find(|t| t.name == name)
}

/// The full `ros1msg` schema text of type `name`: its fields, then each nested type after a
/// `MSG:` separator, as `rosbag` writes them.
pub fn definition(name: &str) -> Result<String, String> {
    let t = type_doc(name).ok_or_else(|| format!("no wire type {name}"))?;
    let mut text = fields(&t);
    let mut nested: Vec<&str> = Vec::new();
    for f in &t.fields {
        if types().iter().any(|u| u.name == f.ty) && !nested.contains(&f.ty) {
            nested.push(f.ty);
        }
    }
    for n in nested {
        let u = type_doc(n).expect("listed above");
        text += &"=".repeat(80);
        text += &format!("\nMSG: {PACKAGE}/{n}\n");
        text += &fields(&u);
    }
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_wire_field_maps_and_the_sizes_add_up_to_the_struct() {
        for t in types() {
            let mut size = 0;
            for f in &t.fields {
                let ty = field_type(f.ty).unwrap();
                // ROS 1 sizes from the ROS 1 type alone, against the compiler's
                let elem = |p: &str| match p {
                    "float64" | "uint64" => 8,
                    "uint32" => 4,
                    _ => 0,
                };
                let ros_size = if let Some((p, n)) = ty.split_once('[') {
                    elem(p) * n.trim_end_matches(']').parse::<usize>().unwrap()
                } else if let Some(n) = ty.strip_prefix("cascade/") {
                    type_doc(n).unwrap().size
                } else {
                    elem(&ty)
                };
                assert_eq!(ros_size, f.size, "{}.{}", t.name, f.name);
                assert_eq!(f.offset, size, "{}.{} is not packed", t.name, f.name);
                size += f.size;
            }
            assert_eq!(size, t.size, "{}: padding at the end", t.name);
        }
    }

    #[test]
    fn a_definition_lists_the_nested_header_once_after_a_separator() {
        let d = definition("PlantSample").unwrap();
        assert!(
            d.starts_with("cascade/Header header\nfloat64[3] position  # m\n"),
            "{d}"
        );
        assert_eq!(d.matches("MSG: cascade/Header\n").count(), 1, "{d}");
        assert!(d.contains("\nuint64 sequence\n"), "{d}");
        assert!(definition("Nope").is_err());
    }
}
