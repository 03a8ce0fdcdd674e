//! Access control: open on loopback, bearer token for writes otherwise.

use axum::http::{header, HeaderMap, Method};
use std::fmt;
use std::net::SocketAddr;

/// Who may write (PATCH/POST/PUT/DELETE). Reads are always open.
///
/// `Debug` never shows the token.
#[derive(Clone, PartialEq, Eq)]
pub enum AccessPolicy {
    /// No token needed (the server is bound to a loopback address).
    Open,
    /// Every write needs `Authorization: Bearer <token>`.
    Token(String),
}

impl fmt::Debug for AccessPolicy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            AccessPolicy::Open => f.write_str("AccessPolicy::Open"),
            AccessPolicy::Token(_) => f.write_str("AccessPolicy::Token(<redacted>)"),
        }
    }
}

/// Why a policy could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AccessError {
    /// A non-loopback bind address needs a token.
    #[error("binding to {0} (not loopback) requires a bearer token")]
    TokenRequired(SocketAddr),
    /// The token is empty or has characters that cannot travel in a header.
    #[error("the bearer token must be non-empty visible ASCII")]
    BadToken,
}

/// Why a request was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum AuthError {
    /// No `Authorization: Bearer` header.
    #[error("this write needs an `Authorization: Bearer <token>` header")]
    Missing,
    /// A token was given but it is wrong.
    #[error("the bearer token is not valid")]
    Invalid,
}

impl AccessPolicy {
    /// The policy for a server bound to `addr`: [`AccessPolicy::Open`] on loopback
    /// (127.0.0.0/8, ::1, or IPv4-mapped loopback), otherwise [`AccessPolicy::Token`], which
    /// needs `token`. A token given for a loopback bind is still enforced.
    pub fn for_bind(addr: SocketAddr, token: Option<String>) -> Result<Self, AccessError> {
        match token {
            Some(t) => Self::token(t),
            None if addr.ip().to_canonical().is_loopback() => Ok(AccessPolicy::Open),
            None => Err(AccessError::TokenRequired(addr)),
        }
    }

    /// A token policy; rejects an empty token or one with non-visible-ASCII characters.
    pub fn token(token: String) -> Result<Self, AccessError> {
        if token.is_empty() || !token.bytes().all(|b| b.is_ascii_graphic()) {
            return Err(AccessError::BadToken);
        }
        Ok(AccessPolicy::Token(token))
    }

    /// Checks one request. Reads (GET, HEAD, OPTIONS) always pass.
    pub fn check(&self, method: &Method, headers: &HeaderMap) -> Result<(), AuthError> {
        let AccessPolicy::Token(expected) = self else {
            return Ok(());
        };
        if matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS) {
            return Ok(());
        }
        let given = headers
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| {
                let (scheme, rest) = v.split_once(' ')?;
                scheme.eq_ignore_ascii_case("bearer").then(|| rest.trim())
            })
            .ok_or(AuthError::Missing)?;
        if ct_eq(given.as_bytes(), expected.as_bytes()) {
            Ok(())
        } else {
            Err(AuthError::Invalid)
        }
    }
}

/// Constant-time comparison: the time depends only on the lengths, not on where bytes differ.
fn ct_eq(a: &[u8], b: &[u8]) -> bool {
    let mut diff = u8::from(a.len() != b.len());
    let n = a.len().max(b.len());
    for i in 0..n {
        let x = a.get(i).copied().unwrap_or(0);
        let y = b.get(i).copied().unwrap_or(0);
        diff |= x ^ y;
    }
    std::hint::black_box(diff) == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ct_eq_compares() {
        assert!(ct_eq(b"abc", b"abc"));
        assert!(!ct_eq(b"abc", b"abd"));
        assert!(!ct_eq(b"abc", b"abcd"));
        assert!(!ct_eq(b"", b"a"));
        assert!(ct_eq(b"", b""));
    }

    #[test]
    fn bind_address_decides_policy() {
        let lo: SocketAddr = "127.0.0.2:8080".parse().unwrap();
        let lo6: SocketAddr = "[::1]:8080".parse().unwrap();
        let mapped: SocketAddr = "[::ffff:127.0.0.1]:8080".parse().unwrap();
        let any: SocketAddr = "0.0.0.0:8080".parse().unwrap();
        assert_eq!(AccessPolicy::for_bind(lo, None), Ok(AccessPolicy::Open));
        assert_eq!(AccessPolicy::for_bind(lo6, None), Ok(AccessPolicy::Open));
        assert_eq!(AccessPolicy::for_bind(mapped, None), Ok(AccessPolicy::Open));
        assert_eq!(
            AccessPolicy::for_bind(any, None),
            Err(AccessError::TokenRequired(any))
        );
        assert!(matches!(
            AccessPolicy::for_bind(any, Some("s3cret".into())),
            Ok(AccessPolicy::Token(_))
        ));
        assert_eq!(
            AccessPolicy::for_bind(any, Some(String::new())),
            Err(AccessError::BadToken)
        );
        let dbg = format!("{:?}", AccessPolicy::token("s3cret".into()).unwrap());
        assert!(!dbg.contains("s3cret"), "{dbg}");
    }
}
