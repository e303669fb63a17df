//! Keyset pagination, one cursor format for every listing (models, runs, tokens): a page
//! holds rows newest first, and its `next_page_token` is the row id of the page's last row
//! in decimal (`[1-9][0-9]{0,17}`, the pattern the OpenAPI document states); the next page
//! is the rows with smaller ids. Anything else is a 400 naming `page_token`. (Ids are not
//! secret and a client gains nothing by forging one: it only starts a page elsewhere.)

use crate::error::{ApiError, ApiResult};

/// The pattern of a page token: a positive decimal row id of at most 18 digits.
pub const PAGE_TOKEN_PATTERN: &str = "^[1-9][0-9]{0,17}$";

/// Default page size when `limit` is absent.
pub const DEFAULT_PAGE_LIMIT: u32 = 50;
/// Largest page size a caller may ask for.
pub const MAX_PAGE_LIMIT: u32 = 500;

/// The row id a `page_token` continues after: exactly [`PAGE_TOKEN_PATTERN`] (no sign,
/// no leading zero, no spaces), else a 400 naming `page_token`.
pub fn decode_page_token(t: &str) -> ApiResult<i64> {
    let well_formed =
        (1..=18).contains(&t.len()) && t.bytes().all(|b| b.is_ascii_digit()) && !t.starts_with('0');
    match t.parse::<i64>() {
        Ok(id) if well_formed => Ok(id),
        _ => Err(ApiError::bad_field(
            "page_token",
            format!("page_token must be the next_page_token of a previous page, got {t:?}"),
        )),
    }
}

/// The token of the page after the one ending at row `id`.
pub fn encode_page_token(id: i64) -> String {
    id.to_string()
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
    fn tokens_round_trip_and_anything_else_is_refused() {
        for id in [1, 2, 49, 999_999_999_999_999_999] {
            assert_eq!(decode_page_token(&encode_page_token(id)).ok(), Some(id));
        }
        for t in [
            "",
            "0",
            "-1",
            "+1",
            "01",
            " 1",
            "1 ",
            "1.0",
            "x",
            "aWQ6Mg",
            "1e3",
            "1000000000000000000",
            "9223372036854775808",
        ] {
            let e = decode_page_token(t).err();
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
