//! The strict safetensors header reader: every rule of docs/reference.md "Model files" is
//! checked here, before any tensor is built, with one [`FormatError`] variant per violation.

use std::collections::{BTreeMap, HashSet};
use std::fmt;

use serde::de::{self, DeserializeSeed, Deserializer, MapAccess, Visitor};
use serde::{Deserialize, Serialize};

use super::FormatError;

/// Largest header this reader accepts: 16 MiB. A 5-member model with two hidden layers has
/// 74 tensors and a header of about 6.6 KB (docs/model-format.md, "Limits"); the reference
/// implementation's 100 MB cap would let a stranger make the server parse 100 MB of JSON
/// before any other check.
pub const HEADER_CAP: u64 = 16 * 1024 * 1024;

/// The only element type model files may hold.
pub const ALLOWED_DTYPE: &str = "F32";

/// Key of the free-form string map in a safetensors header.
pub const METADATA_KEY: &str = "__metadata__";

/// Bytes in one F32 element.
const F32_BYTES: u64 = 4;

/// One tensor as declared in the header.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TensorEntry {
    pub name: String,
    pub dtype: String,
    pub shape: Vec<u64>,
    /// Byte span `[begin, end)` relative to the start of the data section.
    pub begin: u64,
    pub end: u64,
}

impl TensorEntry {
    /// Number of elements (the product of the shape; 1 for a scalar).
    pub fn elements(&self) -> u64 {
        self.shape.iter().product()
    }
}

/// A strictly validated safetensors header: what [`inspect`] returns.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TensorListing {
    /// Length in bytes of the JSON header (the value of the 8-byte prefix).
    pub header_len: u64,
    /// Length in bytes of the data section (everything after the header).
    pub data_len: u64,
    /// Tensors in data order (ascending byte offsets).
    pub tensors: Vec<TensorEntry>,
    /// The raw `__metadata__` map (empty when the header has none).
    pub metadata: BTreeMap<String, String>,
}

impl TensorListing {
    /// Offset in the file where the data section begins.
    pub fn data_start(&self) -> u64 {
        8 + self.header_len
    }

    /// The entry named `name`, if any.
    pub fn tensor(&self, name: &str) -> Option<&TensorEntry> {
        self.tensors.iter().find(|t| t.name == name)
    }
}

/// Validates the header of `bytes` (a whole safetensors file) and lists its tensors without
/// decoding any tensor data.
///
/// After the strict checks pass, the `safetensors` crate parses the file as well; a
/// disagreement is reported as [`FormatError::RejectedBySafetensors`].
pub fn inspect(bytes: &[u8]) -> Result<TensorListing, FormatError> {
    let listing = parse_strict(bytes)?;
    safetensors::SafeTensors::deserialize(bytes).map_err(|e| {
        FormatError::RejectedBySafetensors {
            reason: e.to_string(),
        }
    })?;
    Ok(listing)
}

/// The strict checks alone, in the order the rules are documented.
pub(crate) fn parse_strict(bytes: &[u8]) -> Result<TensorListing, FormatError> {
    let Some((prefix, rest)) = bytes.split_first_chunk::<8>() else {
        return Err(FormatError::FileTooShort { len: bytes.len() });
    };
    let header_len = u64::from_le_bytes(*prefix);
    if header_len > HEADER_CAP {
        return Err(FormatError::HeaderTooLarge {
            header_len,
            cap: HEADER_CAP,
        });
    }
    // `usize` ≥ 64 bits on every target we build for, and `rest.len()` fits in `u64`.
    let available = rest.len() as u64;
    if header_len > available {
        return Err(FormatError::HeaderBeyondFile {
            header_len,
            available,
        });
    }
    // header_len ≤ HEADER_CAP, so it fits in usize.
    let (header, data) = rest.split_at(header_len as usize);
    let text = std::str::from_utf8(header).map_err(|e| FormatError::InvalidUtf8 {
        offset: e.valid_up_to(),
    })?;
    if !text.starts_with('{') {
        return Err(FormatError::HeaderNotObject {
            reason: "the header must begin with `{`".into(),
        });
    }
    let parsed = parse_json(text)?;

    for name in parsed.metadata.keys() {
        check_name(name)?;
    }
    let mut tensors = Vec::with_capacity(parsed.tensors.len());
    for (name, raw) in parsed.tensors {
        check_name(&name)?;
        if raw.dtype != ALLOWED_DTYPE {
            return Err(FormatError::DtypeNotAllowed {
                name,
                dtype: raw.dtype,
            });
        }
        let [begin, end] = raw.data_offsets[..] else {
            return Err(FormatError::InvalidTensorEntry {
                name,
                reason: format!(
                    "data_offsets must be [begin, end], got {} numbers",
                    raw.data_offsets.len()
                ),
            });
        };
        let expected = raw
            .shape
            .iter()
            .try_fold(F32_BYTES, |acc, &d| acc.checked_mul(d));
        let Some(expected) = expected else {
            return Err(FormatError::ShapeOverflow {
                name,
                shape: raw.shape,
            });
        };
        if end < begin {
            return Err(FormatError::InvertedSpan { name, begin, end });
        }
        if end - begin != expected {
            return Err(FormatError::SpanSizeMismatch {
                name,
                shape: raw.shape,
                expected,
                actual: end - begin,
            });
        }
        tensors.push(TensorEntry {
            name,
            dtype: raw.dtype,
            shape: raw.shape,
            begin,
            end,
        });
    }

    // Spans must tile [0, data_end) exactly: sort, then walk with a cursor.
    tensors.sort_by_key(|t| (t.begin, t.end));
    let mut cursor = 0u64;
    for (i, t) in tensors.iter().enumerate() {
        if t.begin > cursor {
            return Err(FormatError::SpanGap {
                name: t.name.clone(),
                begin: cursor,
                end: t.begin,
            });
        }
        if t.begin < cursor {
            // Sorted by begin and tiling so far, so the previous tensor ends at `cursor`.
            let first = i
                .checked_sub(1)
                .map_or_else(String::new, |p| tensors[p].name.clone());
            return Err(FormatError::SpanOverlap {
                first,
                second: t.name.clone(),
            });
        }
        cursor = t.end;
    }
    let data_len = data.len() as u64;
    if cursor != data_len {
        return Err(FormatError::DataLengthMismatch {
            data_end: cursor,
            available: data_len,
        });
    }
    Ok(TensorListing {
        header_len,
        data_len,
        tensors,
        metadata: parsed.metadata,
    })
}

/// Names must be non-empty and free of NUL (C readers would truncate them).
fn check_name(name: &str) -> Result<(), FormatError> {
    if name.is_empty() {
        return Err(FormatError::InvalidName {
            name: name.into(),
            reason: "names must not be empty",
        });
    }
    if name.contains('\0') {
        return Err(FormatError::InvalidName {
            name: name.into(),
            reason: "names must not contain NUL",
        });
    }
    Ok(())
}

/// One tensor entry, exactly the three fields of the format: unknown or repeated fields are
/// errors (serde's derive rejects repeated fields; `deny_unknown_fields` the rest).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTensor {
    dtype: String,
    shape: Vec<u64>,
    /// A `Vec` rather than a pair: serde_json reports a pair of the wrong length as a JSON
    /// syntax error, and this is a malformed entry, not malformed JSON.
    data_offsets: Vec<u64>,
}

struct ParsedHeader {
    /// In header order.
    tensors: Vec<(String, RawTensor)>,
    metadata: BTreeMap<String, String>,
}

/// Parses the header JSON with visitors that see every key (a derived map would silently
/// keep the last of two equal keys). Visitors report structured errors through `slot`, since
/// serde errors can only carry text.
fn parse_json(text: &str) -> Result<ParsedHeader, FormatError> {
    let mut slot = None;
    let mut de = serde_json::Deserializer::from_str(text);
    let result = HeaderSeed { slot: &mut slot }
        .deserialize(&mut de)
        .and_then(|h| de.end().map(|()| h));
    result.map_err(|e| match e.classify() {
        serde_json::error::Category::Data => slot.unwrap_or_else(|| FormatError::InvalidJson {
            reason: e.to_string(),
        }),
        _ => FormatError::InvalidJson {
            reason: e.to_string(),
        },
    })
}

struct HeaderSeed<'a> {
    slot: &'a mut Option<FormatError>,
}

impl<'de> DeserializeSeed<'de> for HeaderSeed<'_> {
    type Value = ParsedHeader;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<ParsedHeader, D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de> Visitor<'de> for HeaderSeed<'_> {
    type Value = ParsedHeader;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a JSON object of tensor entries")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<ParsedHeader, A::Error> {
        let mut seen = HashSet::new();
        let mut tensors = Vec::new();
        let mut metadata = BTreeMap::new();
        while let Some(key) = map.next_key::<String>()? {
            if !seen.insert(key.clone()) {
                *self.slot = Some(FormatError::DuplicateTensor { name: key });
                return Err(de::Error::custom("duplicate key"));
            }
            if key == METADATA_KEY {
                match map.next_value_seed(MetadataSeed {
                    slot: &mut *self.slot,
                }) {
                    Ok(m) => metadata = m,
                    Err(e) => {
                        if self.slot.is_none() {
                            *self.slot = Some(FormatError::MetadataNotStringMap {
                                reason: e.to_string(),
                            });
                        }
                        return Err(e);
                    }
                }
            } else {
                match map.next_value::<RawTensor>() {
                    Ok(t) => tensors.push((key, t)),
                    Err(e) => {
                        *self.slot = Some(FormatError::InvalidTensorEntry {
                            name: key,
                            reason: e.to_string(),
                        });
                        return Err(e);
                    }
                }
            }
        }
        Ok(ParsedHeader { tensors, metadata })
    }
}

struct MetadataSeed<'a> {
    slot: &'a mut Option<FormatError>,
}

impl<'de> DeserializeSeed<'de> for MetadataSeed<'_> {
    type Value = BTreeMap<String, String>;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de> Visitor<'de> for MetadataSeed<'_> {
    type Value = BTreeMap<String, String>;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("an object of string values")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
        let mut out = BTreeMap::new();
        while let Some(key) = map.next_key::<String>()? {
            if out.contains_key(&key) {
                *self.slot = Some(FormatError::DuplicateMetadataKey { key });
                return Err(de::Error::custom("duplicate metadata key"));
            }
            match map.next_value::<String>() {
                Ok(v) => {
                    out.insert(key, v);
                }
                Err(e) => {
                    *self.slot = Some(FormatError::MetadataNotStringMap {
                        reason: format!("the value of `{key}` is not a string ({e})"),
                    });
                    return Err(e);
                }
            }
        }
        Ok(out)
    }
}
