//! Errors of the model file format: one variant per rule of the strict reader (sources and
//! aggregates), each naming the offending tensor, key or field, each with a stable machine
//! code.

use thiserror::Error;

use crate::ModelError;

/// Why a model file was rejected (reading) or could not be produced (writing).
///
/// [`FormatError::code`] gives a short, stable identifier per variant; the registry uses it
/// as the problem+json `type`. Messages are for people and may change; codes may not.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum FormatError {
    /// The file is too short to hold the 8-byte header length.
    #[error("file is {len} bytes long; a safetensors file starts with an 8-byte header length")]
    FileTooShort { len: usize },
    /// The header length is larger than the cap this reader accepts.
    #[error("header length {header_len} bytes exceeds the limit of {cap} bytes")]
    HeaderTooLarge { header_len: u64, cap: u64 },
    /// The header length points past the end of the file.
    #[error(
        "header length {header_len} bytes runs past the end of the file ({available} bytes after the length prefix)"
    )]
    HeaderBeyondFile { header_len: u64, available: u64 },
    /// The header bytes are not UTF-8.
    #[error("header is not valid UTF-8 (first bad byte at header offset {offset})")]
    InvalidUtf8 { offset: usize },
    /// The header is not a JSON object (it must begin with `{`).
    #[error("header is not a JSON object: {reason}")]
    HeaderNotObject { reason: String },
    /// The header is not valid JSON.
    #[error("header is not valid JSON: {reason}")]
    InvalidJson { reason: String },
    /// A key appears twice in the header (a plain JSON map would silently keep the last).
    #[error("`{name}` is declared more than once in the header")]
    DuplicateTensor { name: String },
    /// A key appears twice inside `__metadata__`.
    #[error("metadata key `{key}` appears more than once in `__metadata__`")]
    DuplicateMetadataKey { key: String },
    /// A tensor or metadata name is empty or contains a NUL character.
    #[error("invalid name {name:?}: {reason}")]
    InvalidName { name: String, reason: &'static str },
    /// A tensor entry is not `{"dtype": .., "shape": [..], "data_offsets": [begin, end]}`.
    #[error("tensor `{name}` has a malformed header entry: {reason}")]
    InvalidTensorEntry { name: String, reason: String },
    /// A dtype other than the allowed ones (F32 only).
    #[error("tensor `{name}` has dtype {dtype}; model files hold F32 tensors only")]
    DtypeNotAllowed { name: String, dtype: String },
    /// The element count × element size does not fit in 64 bits.
    #[error("tensor `{name}` has a shape whose byte size overflows: {shape:?}")]
    ShapeOverflow { name: String, shape: Vec<u64> },
    /// `data_offsets` is `[begin, end]` with `end < begin`.
    #[error("tensor `{name}` has data_offsets [{begin}, {end}] with end before begin")]
    InvertedSpan { name: String, begin: u64, end: u64 },
    /// Shape product × dtype size differs from the byte span.
    #[error(
        "tensor `{name}` has shape {shape:?} of {expected} bytes but its data_offsets span {actual} bytes"
    )]
    SpanSizeMismatch {
        name: String,
        shape: Vec<u64>,
        expected: u64,
        actual: u64,
    },
    /// Tensor data leaves unused bytes between two tensors (or before the first).
    #[error(
        "tensor data has a hole: bytes [{begin}, {end}) before tensor `{name}` belong to no tensor"
    )]
    SpanGap { name: String, begin: u64, end: u64 },
    /// Two tensors claim the same bytes.
    #[error("tensors `{first}` and `{second}` overlap in the data section")]
    SpanOverlap { first: String, second: String },
    /// The tensor data does not end exactly at the end of the file.
    #[error(
        "tensor data ends at byte {data_end} of the data section, but the data section is {available} bytes long"
    )]
    DataLengthMismatch { data_end: u64, available: u64 },
    /// `__metadata__` is not a map of strings to strings.
    #[error("`__metadata__` must map strings to strings: {reason}")]
    MetadataNotStringMap { reason: String },
    /// The safetensors crate's own parser rejected a file that passed the strict checks.
    #[error("rejected by the safetensors parser: {reason}")]
    RejectedBySafetensors { reason: String },
    /// `transam.format_version` names a version this reader does not know.
    #[error("unsupported format version {found}; this reader supports versions {supported}")]
    UnsupportedVersion {
        found: String,
        supported: &'static str,
    },
    /// The file is of another kind than the one asked for (a source where an aggregate was
    /// expected, or the other way round).
    #[error("the file is {found}, not {expected}")]
    WrongKind {
        expected: &'static str,
        found: &'static str,
    },
    /// A required metadata key is absent.
    #[error("metadata key `{key}` is missing")]
    MissingMetadataKey { key: &'static str },
    /// A key in the `transam.` namespace that this version does not define.
    #[error("metadata key `{key}` is not defined by format version {version}")]
    UnknownMetadataKey { key: String, version: u32 },
    /// A metadata value that does not parse or is out of range.
    #[error("metadata key `{key}` has an invalid value {value:?}: {reason}")]
    InvalidMetadataValue {
        key: String,
        value: String,
        reason: String,
    },
    /// A tensor the layout requires is not in the file.
    #[error("tensor `{name}` is required by the metadata but missing from the file")]
    MissingTensor { name: String },
    /// A tensor name outside the layout (or with an index beyond the metadata's sizes).
    #[error("tensor `{name}` is not part of the model layout: {reason}")]
    UnknownTensor { name: String, reason: String },
    /// A tensor shape that disagrees with the sizes in the metadata.
    #[error("tensor `{name}` has shape {actual:?} but the metadata ({from}) requires {expected:?}")]
    ShapeMismatch {
        name: String,
        actual: Vec<u64>,
        expected: Vec<u64>,
        from: String,
    },
    /// A NaN or infinity inside a tensor.
    #[error("tensor `{name}` holds a non-finite value ({value}) at flat index {index}")]
    NonFinite {
        name: String,
        index: usize,
        value: f32,
    },
    /// `theta_agg` has a row count other than K + 1 (K = the number of parents).
    #[error(
        "tensor `theta_agg` has {rows} rows but the aggregate lists {parents} parents, so it needs K + 1 = {expected} (one per parent, then the auxiliary row)"
    )]
    ThetaRowsMismatch {
        rows: u64,
        parents: usize,
        expected: u64,
    },
    /// `theta_agg` has a column count other than the state dimension D.
    #[error(
        "tensor `theta_agg` has {columns} columns but transam.state_dim is {state_dim} (one weight per state dimension)"
    )]
    ThetaColumnsMismatch { columns: u64, state_dim: usize },
    /// A parent digest that is not 64 lowercase hexadecimal characters.
    #[error(
        "transam.parents[{index}] is {value:?}: a parent is named by the sha256 of its model file, 64 lowercase hex characters"
    )]
    InvalidParentDigest { index: usize, value: String },
    /// The same parent listed twice.
    #[error(
        "transam.parents lists {digest} twice (rows {first} and {second}); each parent has one row of theta_agg"
    )]
    DuplicateParent {
        digest: String,
        first: usize,
        second: usize,
    },
    /// A `no_aux` aggregate whose auxiliary row is not zero: the model never evaluates the
    /// auxiliary ensemble, so the row would be silently ignored.
    #[error(
        "transam.aggregation_mode is no_aux but theta_agg's auxiliary row (row {row}) is {value} at state dimension {dim}; without the auxiliary model that row must be 0"
    )]
    AuxRowNotZero { row: usize, dim: usize, value: f32 },
    /// The decoded parameters fail [`crate::params::EnsembleParams::validate`] (e.g. a
    /// non-positive standard deviation), or the parameters handed to the writer do.
    #[error("invalid model parameters: {0}")]
    InvalidParams(ModelError),
    /// The metadata handed to the writer disagrees with the parameters.
    #[error("metadata field `{field}` is {metadata} but the parameters have {params}")]
    MetadataMismatch {
        field: &'static str,
        metadata: String,
        params: String,
    },
    /// Reading or writing a file failed.
    #[error("{op} {path}: {reason}")]
    Io {
        op: &'static str,
        path: String,
        reason: String,
    },
}

impl FormatError {
    /// A short, stable, machine-readable identifier of the rule that was violated.
    pub fn code(&self) -> &'static str {
        use FormatError::*;
        match self {
            FileTooShort { .. } => "file_too_short",
            HeaderTooLarge { .. } => "header_too_large",
            HeaderBeyondFile { .. } => "header_beyond_file",
            InvalidUtf8 { .. } => "invalid_utf8",
            HeaderNotObject { .. } => "header_not_object",
            InvalidJson { .. } => "invalid_json",
            DuplicateTensor { .. } => "duplicate_tensor",
            DuplicateMetadataKey { .. } => "duplicate_metadata_key",
            InvalidName { .. } => "invalid_name",
            InvalidTensorEntry { .. } => "invalid_tensor_entry",
            DtypeNotAllowed { .. } => "dtype_not_allowed",
            ShapeOverflow { .. } => "shape_overflow",
            InvertedSpan { .. } => "inverted_span",
            SpanSizeMismatch { .. } => "span_size_mismatch",
            SpanGap { .. } => "span_gap",
            SpanOverlap { .. } => "span_overlap",
            DataLengthMismatch { .. } => "data_length_mismatch",
            MetadataNotStringMap { .. } => "metadata_not_string_map",
            RejectedBySafetensors { .. } => "rejected_by_safetensors",
            UnsupportedVersion { .. } => "unsupported_version",
            WrongKind { .. } => "wrong_kind",
            MissingMetadataKey { .. } => "missing_metadata_key",
            UnknownMetadataKey { .. } => "unknown_metadata_key",
            InvalidMetadataValue { .. } => "invalid_metadata_value",
            MissingTensor { .. } => "missing_tensor",
            UnknownTensor { .. } => "unknown_tensor",
            ShapeMismatch { .. } => "shape_mismatch",
            NonFinite { .. } => "non_finite",
            ThetaRowsMismatch { .. } => "theta_rows_mismatch",
            ThetaColumnsMismatch { .. } => "theta_columns_mismatch",
            InvalidParentDigest { .. } => "invalid_parent_digest",
            DuplicateParent { .. } => "duplicate_parent",
            AuxRowNotZero { .. } => "aux_row_not_zero",
            InvalidParams(_) => "invalid_params",
            MetadataMismatch { .. } => "metadata_mismatch",
            Io { .. } => "io",
        }
    }
}
