//! A safetensors file taken apart and put together byte for byte, with no checks at all:
//! for files the writer would refuse to produce.

/// `len(header) ‖ header ‖ data`: the header's length as 8 little-endian bytes, then the
/// header, then the data section.
pub fn join(header: &[u8], data: &[u8]) -> Vec<u8> {
    let mut out = (header.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(header);
    out.extend_from_slice(data);
    out
}

/// The inverse of [`join`] for a file whose header is UTF-8: (header JSON, data section).
pub fn split(bytes: &[u8]) -> (String, Vec<u8>) {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    (
        String::from_utf8(bytes[8..8 + n].to_vec()).unwrap(),
        bytes[8 + n..].to_vec(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_undoes_join() {
        let file = join(b"{}", &[1, 2, 3]);
        assert_eq!(&file[..8], &2u64.to_le_bytes());
        assert_eq!(split(&file), ("{}".to_string(), vec![1, 2, 3]));
    }
}
