//! Damaged input must be an error, never a crash: a guard around third-party decoders.
//!
//! The parquet crate (and polars on top of it) can panic on damaged bytes instead of
//! returning an error (for example an RLE run whose length varint is too long, found by
//! `tests/all/fuzz_readers.rs`), and the Parquet files we write carry no page checksums that
//! would catch the damage first: the crate does not write them. [`decoding`] runs such a
//! decoder, turns a panic into an error naming what was being read, and keeps the binary's
//! panic hook quiet meanwhile (it reads [`active`]).

use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{anyhow, Result};

/// Guards running now, in any thread (polars decodes on a pool of its own).
static ACTIVE: AtomicUsize = AtomicUsize::new(0);

/// Whether a panic now is a decoder's, which a guard reports as an error.
pub fn active() -> bool {
    ACTIVE.load(Ordering::Relaxed) > 0
}

/// Runs `decode`; a panic inside it becomes the error "damaged {what}: …".
pub fn decoding<T>(what: &str, decode: impl FnOnce() -> Result<T>) -> Result<T> {
    struct Active;
    impl Drop for Active {
        fn drop(&mut self) {
            ACTIVE.fetch_sub(1, Ordering::Relaxed);
        }
    }
    ACTIVE.fetch_add(1, Ordering::Relaxed);
    let _active = Active;
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(decode)) {
        Ok(result) => result,
        Err(payload) => {
            let why = payload
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| payload.downcast_ref::<&str>().copied())
                .unwrap_or("the decoder failed");
            Err(anyhow!("damaged {what}: {why}"))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_decoder_panic_becomes_an_error_and_the_guard_ends() {
        let err = decoding::<()>("Parquet file", || panic!("bad varint")).unwrap_err();
        assert_eq!(err.to_string(), "damaged Parquet file: bad varint");
        assert!(decoding("x", || Ok(3)).unwrap() == 3);
    }
}
