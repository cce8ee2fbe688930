//! The optional API key: a bearer token on both transports, compared in constant time.

use std::fmt;
use std::str::FromStr;

use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

use super::ServeError;

/// A secret that never prints.
#[derive(Clone, PartialEq, Eq)]
pub struct ApiKey(String);

impl fmt::Debug for ApiKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("ApiKey(<redacted>)")
    }
}

impl FromStr for ApiKey {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s.is_empty() {
            return Err("the API key must not be empty".into());
        }
        Ok(Self(s.to_string()))
    }
}

/// Checks `authorization: Bearer <key>`; with no key configured every caller passes.
#[derive(Clone, Debug)]
pub struct Auth {
    // Digests make the comparison independent of the key's length too.
    expected: Option<[u8; 32]>,
}

impl Auth {
    pub fn new(key: Option<&ApiKey>) -> Self {
        Self {
            expected: key.map(|k| Sha256::digest(k.0.as_bytes()).into()),
        }
    }

    pub fn enabled(&self) -> bool {
        self.expected.is_some()
    }

    /// `header` is the raw `authorization` value, if any.
    pub fn check(&self, header: Option<&[u8]>) -> Result<(), ServeError> {
        let Some(expected) = &self.expected else {
            return Ok(());
        };
        let header = header.ok_or(ServeError::Unauthenticated(
            "missing bearer token; send `authorization: Bearer <key>`",
        ))?;
        let token = header
            .strip_prefix(b"Bearer ")
            .or_else(|| header.strip_prefix(b"bearer "))
            .ok_or(ServeError::Unauthenticated(
                "expected `Bearer <key>` in the authorization header",
            ))?;
        let given: [u8; 32] = Sha256::digest(token).into();
        if bool::from(given.ct_eq(expected)) {
            Ok(())
        } else {
            Err(ServeError::Unauthenticated("invalid API key"))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_only_the_exact_bearer_token() {
        let key: ApiKey = "s3cret".parse().unwrap();
        let auth = Auth::new(Some(&key));
        assert!(auth.check(Some(b"Bearer s3cret")).is_ok());
        assert_eq!(
            auth.check(Some(b"Bearer s3cre")).unwrap_err().reason(),
            "unauthenticated"
        );
        assert!(auth.check(Some(b"Bearer s3cret ")).is_err());
        assert!(auth.check(Some(b"s3cret")).is_err());
        assert!(auth.check(None).is_err());
        assert!(Auth::new(None).check(None).is_ok());
        assert_eq!(format!("{key:?}"), "ApiKey(<redacted>)");
        assert!("".parse::<ApiKey>().is_err());
    }
}
