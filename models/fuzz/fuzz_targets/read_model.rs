//! The reader's contract on arbitrary bytes: no panic; an error, or a model that validates
//! and survives a write/read cycle unchanged.
#![no_main]

use libfuzzer_sys::fuzz_target;
use transam_models::format::{inspect, read_model, write_model};

fuzz_target!(|bytes: &[u8]| {
    let listing = inspect(bytes);
    if let Ok(file) = read_model(bytes) {
        assert!(listing.is_ok(), "read_model accepted what inspect rejects");
        assert!(file.params.validate().is_ok());
        let again = write_model(&file).expect("an accepted model writes");
        assert_eq!(read_model(&again).ok(), Some(file));
    }
});
