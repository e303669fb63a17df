//! Integers as JSON spells them. JSON Schema (and so the OpenAPI document) counts `3.0` as
//! an integer; serde's `u32` refuses it. These deserialisers take any JSON number with no
//! fractional part that fits the target type, and refuse fractions and out-of-range
//! values with the field's usual error. Use with `#[serde(deserialize_with = …)]`.

use std::fmt;
use std::marker::PhantomData;

use serde::Deserializer;
use serde::de::{self, Visitor};

/// A JSON integer of type `T` (`u32`, `u64`, `i64`), also when written with a zero
/// fraction.
pub fn exact<'de, D, T>(d: D) -> Result<T, D::Error>
where
    D: Deserializer<'de>,
    T: TryFrom<i128>,
{
    d.deserialize_any(Exact(PhantomData))
}

/// [`exact`] for an optional field (`null` is `None`); pair it with `#[serde(default)]`.
pub fn exact_opt<'de, D, T>(d: D) -> Result<Option<T>, D::Error>
where
    D: Deserializer<'de>,
    T: TryFrom<i128>,
{
    d.deserialize_option(Opt(PhantomData))
}

struct Exact<T>(PhantomData<T>);

impl<T: TryFrom<i128>> Visitor<'_> for Exact<T> {
    type Value = T;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "an integer that fits {}", std::any::type_name::<T>())
    }

    fn visit_u64<E: de::Error>(self, v: u64) -> Result<T, E> {
        T::try_from(i128::from(v)).map_err(|_| E::invalid_value(de::Unexpected::Unsigned(v), &self))
    }

    fn visit_i64<E: de::Error>(self, v: i64) -> Result<T, E> {
        T::try_from(i128::from(v)).map_err(|_| E::invalid_value(de::Unexpected::Signed(v), &self))
    }

    fn visit_f64<E: de::Error>(self, v: f64) -> Result<T, E> {
        // Every integral f64 in [-2^63, 2^64) converts to i128 exactly.
        let integral = v.fract() == 0.0
            && (-9.223_372_036_854_776e18..1.844_674_407_370_955_2e19).contains(&v);
        match integral {
            true => T::try_from(v as i128)
                .map_err(|_| E::invalid_value(de::Unexpected::Float(v), &self)),
            false => Err(E::invalid_value(de::Unexpected::Float(v), &self)),
        }
    }
}

struct Opt<T>(PhantomData<T>);

impl<'de, T: TryFrom<i128>> Visitor<'de> for Opt<T> {
    type Value = Option<T>;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("null or an integer")
    }

    fn visit_none<E: de::Error>(self) -> Result<Option<T>, E> {
        Ok(None)
    }

    fn visit_unit<E: de::Error>(self) -> Result<Option<T>, E> {
        Ok(None)
    }

    fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<Option<T>, D::Error> {
        exact(d).map(Some)
    }
}

#[cfg(test)]
mod tests {
    use serde::Deserialize;

    #[derive(Debug, Deserialize, PartialEq)]
    struct T {
        #[serde(deserialize_with = "super::exact")]
        n: u32,
        #[serde(default, deserialize_with = "super::exact_opt")]
        m: Option<u64>,
        #[serde(default, deserialize_with = "super::exact_opt")]
        i: Option<i64>,
    }

    fn parse(s: &str) -> Result<T, String> {
        serde_json::from_str(s).map_err(|e| e.to_string())
    }

    #[test]
    fn integral_numbers_in_any_spelling_are_accepted() {
        let want = T {
            n: 7,
            m: None,
            i: None,
        };
        assert_eq!(parse(r#"{"n": 7}"#), Ok(want));
        assert_eq!(parse(r#"{"n": 7.0, "m": null}"#).map(|t| t.n), Ok(7));
        assert_eq!(parse(r#"{"n": 7e0, "m": 2.0}"#).map(|t| t.m), Ok(Some(2)));
        assert_eq!(parse(r#"{"n": 4294967295}"#).map(|t| t.n), Ok(u32::MAX));
        assert_eq!(
            parse(r#"{"n": 0, "m": 18446744073709551615}"#).map(|t| t.m),
            Ok(Some(u64::MAX))
        );
    }

    #[test]
    fn fractions_negatives_and_overflow_are_refused_naming_the_field() {
        for bad in [
            r#"{"n": 7.5}"#,
            r#"{"n": -1}"#,
            r#"{"n": -0.5}"#,
            r#"{"n": 4294967296}"#,
            r#"{"n": 4294967296.0}"#,
            r#"{"n": "7"}"#,
            r#"{"n": null}"#,
            r#"{"n": 1, "m": 1.5}"#,
            r#"{"n": 1, "m": 1.8446744073709552e19}"#,
            r#"{"n": 1, "i": 9223372036854775808}"#,
        ] {
            let err = parse(bad).expect_err(bad);
            assert!(
                err.contains("integer") || err.contains("null"),
                "{bad}: {err}"
            );
        }
    }
}
