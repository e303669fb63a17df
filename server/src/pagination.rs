//! Keyset pagination, one cursor format for every listing (models, runs): a page holds
//! rows newest first, and its `next_page_token` is the opaque URL-safe base64 of
//! `id:N`, N the (positive) row id of the page's last row; the next page is the rows with
//! smaller ids. A token this server could not have issued is a 400 naming `page_token`.

use base64::Engine;

use crate::error::{ApiError, ApiResult};

/// Default page size when `limit` is absent.
pub const DEFAULT_PAGE_LIMIT: u32 = 50;
/// Largest page size a caller may ask for.
pub const MAX_PAGE_LIMIT: u32 = 500;

/// The row id a `page_token` continues after. Refuses anything that is not a token of
/// [`encode_page_token`] for a positive id (row ids start at 1).
pub fn decode_page_token(t: &str) -> ApiResult<i64> {
    let bad = || ApiError::bad_field("page_token", "page_token is not a token this server issued");
    let raw = base64::engine::general_purpose::URL_SAFE_NO_PAD
        .decode(t)
        .map_err(|_| bad())?;
    let s = String::from_utf8(raw).map_err(|_| bad())?;
    s.strip_prefix("id:")
        .and_then(|n| n.parse::<i64>().ok())
        .filter(|&n| n > 0)
        .ok_or_else(bad)
}

/// The token of the page after the one ending at row `id`.
pub fn encode_page_token(id: i64) -> String {
    base64::engine::general_purpose::URL_SAFE_NO_PAD.encode(format!("id:{id}"))
}

/// The page size: `limit`, 1 to [`MAX_PAGE_LIMIT`] (default [`DEFAULT_PAGE_LIMIT`]); else
/// a 400 naming `limit`.
pub fn page_limit(limit: Option<u32>) -> ApiResult<i64> {
    match limit.unwrap_or(DEFAULT_PAGE_LIMIT) {
        n @ 1..=MAX_PAGE_LIMIT => Ok(i64::from(n)),
        n => Err(ApiError::bad_field(
            "limit",
            format!("limit must be between 1 and {MAX_PAGE_LIMIT}, got {n}"),
        )),
    }
}

/// The `next_page_token` of a page whose query fetched `fetched` rows for a page of
/// `limit` (one more than the page, to learn whether there is a next one) and whose last
/// row has id `last_id`; `None` on the last page.
pub fn next_page_token(fetched: usize, limit: i64, last_id: Option<i64>) -> Option<String> {
    if fetched as i64 > limit {
        last_id.map(encode_page_token)
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_round_trip_and_forgeries_are_refused() {
        for id in [1, 2, 49, i64::MAX] {
            assert_eq!(decode_page_token(&encode_page_token(id)).ok(), Some(id));
        }
        let forged = |s: &str| base64::engine::general_purpose::URL_SAFE_NO_PAD.encode(s);
        for t in [
            "!!!".to_string(),
            String::new(),
            forged("id:0"),
            forged("id:-1"),
            forged("id:x"),
            forged("7"),
            encode_page_token(0),
            encode_page_token(-5),
        ] {
            let e = decode_page_token(&t).err();
            assert!(
                e.as_ref()
                    .is_some_and(|e| e.status == axum::http::StatusCode::BAD_REQUEST),
                "{t:?} was accepted"
            );
            assert_eq!(e.and_then(|e| e.field).as_deref(), Some("page_token"));
        }
    }

    #[test]
    fn limits() {
        assert_eq!(page_limit(None).ok(), Some(50));
        assert_eq!(page_limit(Some(1)).ok(), Some(1));
        assert_eq!(page_limit(Some(500)).ok(), Some(500));
        assert!(page_limit(Some(0)).is_err());
        assert!(page_limit(Some(501)).is_err());
    }

    #[test]
    fn next_token_only_when_there_was_one_more_row() {
        assert_eq!(next_page_token(3, 3, Some(7)), None);
        assert_eq!(next_page_token(4, 3, Some(7)), Some(encode_page_token(7)));
        assert_eq!(next_page_token(0, 3, None), None);
    }
}
