//! CDR (little endian, XCDR1 "plain") encoding of exo's payloads and their `ros2msg` schemas.
//!
//! Every payload is a padding-free `#[repr(C)]` struct whose fields are ordered so that each sits
//! at a multiple of its own size: its CDR body is then the packed little-endian struct behind
//! the 4-byte encapsulation header (`00 01 00 00`). The encoder still aligns every primitive as
//! CDR requires, so the bytes stay valid CDR even if a struct ever changed. Fixed arrays carry no
//! length prefix in CDR; a two-dimensional array is written as one flat array in row order.
//!
//! [`cdr_message!`] declares a payload's fields once; the schema text, the encoder and the
//! decoder all come from that one list, so they cannot disagree.

/// The encapsulation header: CDR, little endian.
pub const ENCAPSULATION: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// A message body that cannot be decoded as the payload its channel names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CdrDecodeError {
    /// Fewer bytes than the payload needs.
    TooShort { needed: usize, have: usize },
    /// The encapsulation header is not CDR little endian.
    Encapsulation([u8; 4]),
}

impl std::fmt::Display for CdrDecodeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::TooShort { needed, have } => {
                write!(f, "message body too short: {have} bytes, needs {needed}")
            }
            Self::Encapsulation(h) => {
                write!(f, "encapsulation header {h:02x?} is not CDR little endian")
            }
        }
    }
}

impl std::error::Error for CdrDecodeError {}

/// Appends CDR to a buffer (the encapsulation header first).
#[derive(Debug)]
pub struct CdrWriter<'a> {
    out: &'a mut Vec<u8>,
    start: usize,
}

impl<'a> CdrWriter<'a> {
    /// Clears `out` and writes the encapsulation header.
    pub fn new(out: &'a mut Vec<u8>) -> Self {
        out.clear();
        out.extend_from_slice(&ENCAPSULATION);
        Self { out, start: 4 }
    }

    fn align(&mut self, size: usize) {
        while !(self.out.len() - self.start).is_multiple_of(size) {
            self.out.push(0);
        }
    }

    /// Writes `bytes` (a little-endian primitive of `bytes.len()` bytes) aligned to its size.
    pub fn primitive(&mut self, bytes: &[u8]) {
        self.align(bytes.len());
        self.out.extend_from_slice(bytes);
    }
}

/// Reads CDR from a message body.
#[derive(Debug)]
pub struct CdrReader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header.
    pub fn new(data: &'a [u8]) -> Result<Self, CdrDecodeError> {
        let header: [u8; 4] =
            data.get(..4)
                .and_then(|h| h.try_into().ok())
                .ok_or(CdrDecodeError::TooShort {
                    needed: 4,
                    have: data.len(),
                })?;
        if header != ENCAPSULATION {
            return Err(CdrDecodeError::Encapsulation(header));
        }
        Ok(Self { data, pos: 4 })
    }

    /// The next `N`-byte primitive, aligned to its size.
    pub fn primitive<const N: usize>(&mut self) -> Result<[u8; N], CdrDecodeError> {
        while !(self.pos - 4).is_multiple_of(N) {
            self.pos += 1;
        }
        let end = self.pos + N;
        let bytes = self
            .data
            .get(self.pos..end)
            .and_then(|b| <[u8; N]>::try_from(b).ok())
            .ok_or(CdrDecodeError::TooShort {
                needed: end,
                have: self.data.len(),
            })?;
        self.pos = end;
        Ok(bytes)
    }
}

/// A field type that CDR can carry: its `ros2msg` type and its encoding.
pub trait CdrField: Sized {
    /// The `ros2msg` type, e.g. `float64[8]` or `exo/Header`.
    fn ros_type() -> String;
    fn put(&self, w: &mut CdrWriter<'_>);
    fn get(r: &mut CdrReader<'_>) -> Result<Self, CdrDecodeError>;
    /// Appends the value as JSON, the way standard decoders present it (nested types as
    /// objects, arrays flat), so tests can compare with what they decode.
    fn json(&self, out: &mut String);
    /// A test value: every primitive in it different, drawn from `counter`.
    fn example(counter: &mut u64) -> Self;
}

/// A primitive CDR type.
pub trait CdrPrimitive: Sized + Copy + Default + std::fmt::Debug {
    const ROS: &'static str;
    fn put(&self, w: &mut CdrWriter<'_>);
    fn get(r: &mut CdrReader<'_>) -> Result<Self, CdrDecodeError>;
    /// A test value from `counter` (distinct for distinct counters within the type's range).
    fn example(counter: &mut u64) -> Self;
}

/// Test values: exact in binary, negative where signed, beyond 2^53 for 64-bit integers.
mod examples {
    pub(super) fn u8_(k: u64) -> u8 {
        (k % 251) as u8
    }
    pub(super) fn u32_(k: u64) -> u32 {
        (k as u32).wrapping_mul(2_654_435_761) | 1
    }
    pub(super) fn i32_(k: u64) -> i32 {
        -(k as i32) * 1000 - 7
    }
    pub(super) fn u64_(k: u64) -> u64 {
        (1u64 << 60) + k * 1_000_003
    }
    pub(super) fn i64_(k: u64) -> i64 {
        -(1i64 << 55) - k as i64
    }
    pub(super) fn f64_(k: u64) -> f64 {
        k as f64 * 0.375 - 20.5
    }
}

macro_rules! primitive {
    ($($t:ty => $ros:literal, $n:literal, $example:ident);* $(;)?) => {$(
        impl CdrPrimitive for $t {
            const ROS: &'static str = $ros;
            fn put(&self, w: &mut CdrWriter<'_>) {
                w.primitive(&self.to_le_bytes());
            }
            fn get(r: &mut CdrReader<'_>) -> Result<Self, CdrDecodeError> {
                Ok(<$t>::from_le_bytes(r.primitive::<$n>()?))
            }
            fn example(counter: &mut u64) -> Self {
                *counter += 1;
                examples::$example(*counter)
            }
        }
        impl CdrField for $t {
            fn ros_type() -> String {
                $ros.to_string()
            }
            fn put(&self, w: &mut CdrWriter<'_>) {
                CdrPrimitive::put(self, w)
            }
            fn get(r: &mut CdrReader<'_>) -> Result<Self, CdrDecodeError> {
                <$t as CdrPrimitive>::get(r)
            }
            fn json(&self, out: &mut String) {
                out.push_str(&format!("{self:?}"));
            }
            fn example(counter: &mut u64) -> Self {
                <$t as CdrPrimitive>::example(counter)
            }
        }
    )*};
}

primitive! {
    u8 => "uint8", 1, u8_;
    u32 => "uint32", 4, u32_;
    i32 => "int32", 4, i32_;
    u64 => "uint64", 8, u64_;
    i64 => "int64", 8, i64_;
    f64 => "float64", 8, f64_;
}

impl<T: CdrPrimitive, const N: usize> CdrField for [T; N] {
    fn ros_type() -> String {
        format!("{}[{N}]", T::ROS)
    }
    fn put(&self, w: &mut CdrWriter<'_>) {
        for v in self {
            v.put(w);
        }
    }
    fn get(r: &mut CdrReader<'_>) -> Result<Self, CdrDecodeError> {
        let mut out = [T::default(); N];
        for v in &mut out {
            *v = T::get(r)?;
        }
        Ok(out)
    }
    fn json(&self, out: &mut String) {
        json_list(self.iter(), out);
    }
    fn example(counter: &mut u64) -> Self {
        let mut out = [T::default(); N];
        for v in &mut out {
            *v = T::example(counter);
        }
        out
    }
}

fn json_list<'a, T: std::fmt::Debug + 'a>(values: impl Iterator<Item = &'a T>, out: &mut String) {
    out.push('[');
    for (i, v) in values.enumerate() {
        if i > 0 {
            out.push(',');
        }
        out.push_str(&format!("{v:?}"));
    }
    out.push(']');
}

impl<T: CdrPrimitive, const N: usize, const M: usize> CdrField for [[T; M]; N] {
    fn ros_type() -> String {
        format!("{}[{}]", T::ROS, N * M)
    }
    fn put(&self, w: &mut CdrWriter<'_>) {
        for row in self {
            for v in row {
                v.put(w);
            }
        }
    }
    fn get(r: &mut CdrReader<'_>) -> Result<Self, CdrDecodeError> {
        let mut out = [[T::default(); M]; N];
        for row in &mut out {
            for v in row {
                *v = T::get(r)?;
            }
        }
        Ok(out)
    }
    fn json(&self, out: &mut String) {
        json_list(self.iter().flatten(), out);
    }
    fn example(counter: &mut u64) -> Self {
        let mut out = [[T::default(); M]; N];
        for row in &mut out {
            for v in row {
                *v = T::example(counter);
            }
        }
        out
    }
}

/// A payload recorded as one MCAP channel: schema name and text, encoder, decoder.
pub trait CdrMessage: Sized + Copy {
    /// Schema name, `exo/msg/<Type>`.
    const SCHEMA_NAME: &'static str;
    /// The `ros2msg` definition, with the definitions of nested types appended.
    fn schema_text() -> String;
    /// Encodes into `out` (cleared first).
    fn encode(&self, out: &mut Vec<u8>);
    /// Decodes a message body.
    fn decode(data: &[u8]) -> Result<Self, CdrDecodeError>;
    /// The value as a JSON object of its schema's fields (see [`CdrField::json`]).
    fn to_json(&self) -> String;
    /// A test value with every primitive different (see [`CdrField::example`]).
    fn example() -> Self;
}

/// Separator of nested definitions in a `ros2msg` schema (as rosbag2 writes it).
pub const NESTED_SEPARATOR: &str =
    "================================================================================\n";

/// `uses_header`: a message type has a nested `exo/Header` definition appended.
pub(crate) fn schema_with_header(fields: &[(String, &str)], uses_header: bool) -> String {
    let mut text = String::new();
    for (ty, name) in fields {
        text.push_str(&format!("{ty} {name}\n"));
    }
    if uses_header {
        text.push_str(NESTED_SEPARATOR);
        text.push_str("MSG: exo/Header\n");
        for (ty, name) in HEADER_FIELDS {
            text.push_str(&format!("{ty} {name}\n"));
        }
    }
    text
}

/// Bytes of the header's fields before the timing stamps (`seq`, `source_seq`, `t_ns`,
/// `instance`): the whole header of a recording made before the stamps existed.
const UNTIMED_HEADER_BYTES: usize = 32;

/// True if a schema text's `exo/Header` has the timing stamps (those of recordings made before
/// they existed do not).
pub fn schema_has_timing(schema_text: &str) -> bool {
    schema_text
        .split_once("MSG: exo/Header")
        .is_some_and(|(_, header)| header.lines().any(|l| l.trim() == "uint64 woke_ns"))
}

/// A message body recorded before the headers carried timing stamps, in today's layout: the
/// two stamps inserted as 0 after the header's first four fields. Every message begins with its
/// header, and 16 bytes keep the alignment of all that follows. None if the body is too short
/// to hold an old header (its decode then reports what is missing).
pub fn with_untimed_header(data: &[u8]) -> Option<Vec<u8>> {
    let at = ENCAPSULATION.len() + UNTIMED_HEADER_BYTES;
    let (head, rest) = (data.get(..at)?, data.get(at..)?);
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(head);
    out.extend_from_slice(&[0; 16]);
    out.extend_from_slice(rest);
    Some(out)
}

const HEADER_FIELDS: [(&str, &str); 6] = [
    ("uint64", "seq"),
    ("uint64", "source_seq"),
    ("uint64", "t_ns"),
    ("uint64", "instance"),
    ("uint64", "woke_ns"),
    ("uint64", "sent_ns"),
];

impl CdrField for ipc_types::Header {
    fn ros_type() -> String {
        "exo/Header".to_string()
    }
    fn put(&self, w: &mut CdrWriter<'_>) {
        for v in [
            self.seq,
            self.source_seq,
            self.t_ns,
            self.instance,
            self.woke_ns,
            self.sent_ns,
        ] {
            CdrPrimitive::put(&v, w);
        }
    }
    fn get(r: &mut CdrReader<'_>) -> Result<Self, CdrDecodeError> {
        Ok(Self {
            seq: <u64 as CdrPrimitive>::get(r)?,
            source_seq: <u64 as CdrPrimitive>::get(r)?,
            t_ns: <u64 as CdrPrimitive>::get(r)?,
            instance: <u64 as CdrPrimitive>::get(r)?,
            woke_ns: <u64 as CdrPrimitive>::get(r)?,
            sent_ns: <u64 as CdrPrimitive>::get(r)?,
        })
    }
    fn json(&self, out: &mut String) {
        out.push_str(&format!(
            "{{\"seq\":{},\"source_seq\":{},\"t_ns\":{},\"instance\":{},\"woke_ns\":{},\"sent_ns\":{}}}",
            self.seq, self.source_seq, self.t_ns, self.instance, self.woke_ns, self.sent_ns
        ));
    }
    fn example(counter: &mut u64) -> Self {
        Self {
            seq: <u64 as CdrPrimitive>::example(counter),
            source_seq: <u64 as CdrPrimitive>::example(counter),
            t_ns: <u64 as CdrPrimitive>::example(counter),
            instance: <u64 as CdrPrimitive>::example(counter),
            woke_ns: <u64 as CdrPrimitive>::example(counter),
            sent_ns: <u64 as CdrPrimitive>::example(counter),
        }
    }
}

/// Declares a payload's fields (in struct order) for CDR: `name` or `name as "schema_name"`
/// (`ros2msg` field names start with a letter, so `_reserved` is written as `reserved`).
macro_rules! cdr_message {
    ($t:ident { $($field:ident $(as $ros_name:literal)?: $ft:ty),* $(,)? }) => {
        impl $crate::cdr::CdrMessage for $t {
            const SCHEMA_NAME: &'static str = concat!("exo/msg/", stringify!($t));
            fn schema_text() -> String {
                let fields: Vec<(String, &str)> = vec![$((
                    <$ft as $crate::cdr::CdrField>::ros_type(),
                    $crate::cdr::cdr_message!(@name $field $($ros_name)?),
                )),*];
                let uses_header = fields.iter().any(|(ty, _)| ty == "exo/Header");
                $crate::cdr::schema_with_header(&fields, uses_header)
            }
            fn encode(&self, out: &mut Vec<u8>) {
                let mut w = $crate::cdr::CdrWriter::new(out);
                $($crate::cdr::CdrField::put(&self.$field, &mut w);)*
            }
            fn decode(data: &[u8]) -> Result<Self, $crate::cdr::CdrDecodeError> {
                let mut r = $crate::cdr::CdrReader::new(data)?;
                Ok(Self { $($field: <$ft as $crate::cdr::CdrField>::get(&mut r)?),* })
            }
            fn to_json(&self) -> String {
                let mut out = String::from("{");
                let mut first = true;
                $(
                    if !first {
                        out.push(',');
                    }
                    first = false;
                    out.push_str(&format!(
                        "\"{}\":",
                        $crate::cdr::cdr_message!(@name $field $($ros_name)?)
                    ));
                    $crate::cdr::CdrField::json(&self.$field, &mut out);
                )*
                let _ = first;
                out.push('}');
                out
            }
            fn example() -> Self {
                let mut counter = 0u64;
                Self { $($field: <$ft as $crate::cdr::CdrField>::example(&mut counter)),* }
            }
        }
    };
    (@name $field:ident $ros_name:literal) => { $ros_name };
    (@name $field:ident) => { stringify!($field) };
}
pub(crate) use cdr_message;
