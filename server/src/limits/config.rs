//! What the limits are: their defaults, [`LimitsConfig`] (flags `--header-timeout-secs`,
//! … of `transam-registry serve`, part of the service's `Config`) and [`RateLimit`]. The
//! layers that enforce them are the parent module's.

use std::num::NonZeroU32;
use std::time::Duration;

use governor::Quota;

/// Default bound on a request head, and on an idle keep-alive connection: 20 s.
pub const DEFAULT_HEADER_TIMEOUT: Duration = Duration::from_secs(20);
/// Default longest pause within a request body: 30 s.
pub const DEFAULT_BODY_IDLE_TIMEOUT: Duration = Duration::from_secs(30);
/// Default bound on a whole request body: 300 s (a 64 MiB body then needs ≥ 224 KB/s).
pub const DEFAULT_BODY_TIMEOUT: Duration = Duration::from_secs(300);
/// Default number of uploads in progress at once.
pub const DEFAULT_MAX_CONCURRENT_UPLOADS: usize = 8;
/// Default sustained rate per client, requests per second.
pub const DEFAULT_RATE_PER_SECOND: f64 = 100.0;
/// Default burst per client, requests.
pub const DEFAULT_RATE_BURST: u32 = 200;
/// The bounds (flags `--header-timeout-secs`, … of `transam-registry serve`). `None` (a
/// flag's 0) removes a bound.
#[derive(Debug, Clone)]
pub struct LimitsConfig {
    /// From the start of waiting for a request head (a new connection, or the end of the
    /// previous response on a keep-alive one) to its end; then the connection is closed.
    pub header_timeout: Option<Duration>,
    /// Longest wait for the next byte of a request body.
    pub body_idle_timeout: Option<Duration>,
    /// Longest time from a request's head to the end of its body.
    pub body_timeout: Option<Duration>,
    /// Uploads (`POST /api/v1/models`) in progress at once; 0: no cap.
    pub max_concurrent_uploads: usize,
    /// Requests per client (token, else address).
    pub rate_limit: Option<RateLimit>,
}

impl Default for LimitsConfig {
    fn default() -> Self {
        LimitsConfig {
            header_timeout: Some(DEFAULT_HEADER_TIMEOUT),
            body_idle_timeout: Some(DEFAULT_BODY_IDLE_TIMEOUT),
            body_timeout: Some(DEFAULT_BODY_TIMEOUT),
            max_concurrent_uploads: DEFAULT_MAX_CONCURRENT_UPLOADS,
            rate_limit: Some(RateLimit::DEFAULT),
        }
    }
}

impl LimitsConfig {
    /// No bound at all (what `axum::serve` did before the limits existed; benchmarks).
    pub fn none() -> Self {
        LimitsConfig {
            header_timeout: None,
            body_idle_timeout: None,
            body_timeout: None,
            max_concurrent_uploads: 0,
            rate_limit: None,
        }
    }
}

/// A sustained rate with a burst: a client may send `burst` requests at once, then one
/// every 1/`per_second` s. Valid by construction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateLimit {
    per_second: f64,
    pub(super) quota: Quota,
}

impl RateLimit {
    /// 100 requests per second, bursts of 200.
    pub const DEFAULT: RateLimit = RateLimit {
        per_second: DEFAULT_RATE_PER_SECOND,
        quota: Quota::per_second(nonzero(DEFAULT_RATE_PER_SECOND as u32))
            .allow_burst(nonzero(DEFAULT_RATE_BURST)),
    };

    /// `per_second` > 0 (fractions allowed: 0.001 is one request in 1000 s), `burst` ≥ 1.
    pub fn new(per_second: f64, burst: u32) -> Result<Self, String> {
        let burst = NonZeroU32::new(burst).ok_or("the rate-limit burst must be at least 1")?;
        if !(per_second.is_finite() && per_second > 0.0) {
            return Err(format!(
                "the rate limit must be a positive number of requests per second, got {per_second}"
            ));
        }
        let period = Duration::try_from_secs_f64(1.0 / per_second)
            .map_err(|_| format!("the rate limit {per_second}/s is too small"))?;
        let quota = Quota::with_period(period)
            .ok_or_else(|| format!("the rate limit {per_second}/s is too large"))?
            .allow_burst(burst);
        Ok(RateLimit { per_second, quota })
    }

    pub fn per_second(&self) -> f64 {
        self.per_second
    }

    pub fn burst(&self) -> u32 {
        self.quota.burst_size().get()
    }
}

/// A non-zero constant (checked at compile time: only called in `const` items).
const fn nonzero(n: u32) -> NonZeroU32 {
    match NonZeroU32::new(n) {
        Some(n) => n,
        None => panic!("zero where a non-zero constant was needed"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rate_limits_are_valid_by_construction() {
        let r = RateLimit::new(0.5, 4).unwrap();
        assert_eq!((r.per_second(), r.burst()), (0.5, 4));
        assert_eq!(r.quota.replenish_interval(), Duration::from_secs(2));
        assert_eq!(RateLimit::DEFAULT, RateLimit::new(100.0, 200).unwrap());
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e-300, 1e12] {
            assert!(RateLimit::new(bad, 1).is_err(), "{bad}");
        }
        assert!(RateLimit::new(1.0, 0).unwrap_err().contains("burst"));
    }
}
