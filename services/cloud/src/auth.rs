//! Who may do what: bearer tokens with three roles, checked per endpoint.
//!
//! | role | may |
//! |---|---|
//! | `fleet` | plan, predict, post trip reports, read routes and vehicle types |
//! | `viewer` | every read-only `GET` (routes, vehicle types, models, plan log, trip reports, `/metrics`) |
//! | `admin` | everything, including writing routes, vehicle types and models |
//!
//! `/healthz` and `/readyz` are open (probes carry no token). `/metrics` needs `viewer` or
//! `admin`: open on the service port it would tell anyone the fleet's size and activity.
//!
//! Tokens are kept as SHA-256 digests only, so neither `Debug` output nor a heap dump shows
//! them, and a presented token is compared with every configured one in constant time (the
//! digests have one length, [`subtle`] compares without early exit, and the loop never
//! stops at a match). No token is ever logged.
//!
//! Secure by default, friendly on a laptop: with no token configured the service serves
//! without authentication only on a loopback address (with a warning); on any other address
//! it refuses to start unless `--insecure-no-auth` is given ([`AuthMode::decide`]).

use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use sha2::{Digest, Sha256};
use subtle::{ConditionallySelectable, ConstantTimeEq};

use crate::error::ApiError;

/// A token's role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Role {
    Fleet,
    Admin,
    Viewer,
}

impl Role {
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Fleet => "fleet",
            Role::Admin => "admin",
            Role::Viewer => "viewer",
        }
    }

    fn code(self) -> u8 {
        match self {
            Role::Fleet => 1,
            Role::Admin => 2,
            Role::Viewer => 3,
        }
    }

    fn from_code(code: u8) -> Option<Self> {
        match code {
            1 => Some(Role::Fleet),
            2 => Some(Role::Admin),
            3 => Some(Role::Viewer),
            _ => None,
        }
    }
}

/// Configured tokens, as digests. `Debug` shows only how many each role has.
#[derive(Clone, Default, PartialEq)]
pub struct Tokens {
    digests: Vec<([u8; 32], Role)>,
}

impl std::fmt::Debug for Tokens {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let count = |r| self.digests.iter().filter(|(_, role)| *role == r).count();
        write!(
            f,
            "Tokens {{ fleet: {}, admin: {}, viewer: {} }}",
            count(Role::Fleet),
            count(Role::Admin),
            count(Role::Viewer)
        )
    }
}

fn digest(token: &str) -> [u8; 32] {
    Sha256::digest(token.as_bytes()).into()
}

impl Tokens {
    /// Adds one token (surrounding whitespace is not part of it; empty ones are skipped).
    pub fn add(&mut self, role: Role, token: &str) {
        let token = token.trim();
        if !token.is_empty() {
            self.digests.push((digest(token), role));
        }
    }

    /// Adds the comma-separated tokens of an environment variable.
    pub fn add_list(&mut self, role: Role, list: &str) {
        for t in list.split(',') {
            self.add(role, t);
        }
    }

    /// Adds every line of `path` (blank lines and lines starting with `#` are skipped).
    pub fn add_file(&mut self, role: Role, path: &Path) -> anyhow::Result<()> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            anyhow::anyhow!(
                "reading the {} token file {}: {e}",
                role.as_str(),
                path.display()
            )
        })?;
        let before = self.digests.len();
        for line in text.lines().filter(|l| !l.trim_start().starts_with('#')) {
            self.add(role, line);
        }
        anyhow::ensure!(
            self.digests.len() > before,
            "the {} token file {} holds no token",
            role.as_str(),
            path.display()
        );
        Ok(())
    }

    /// True when no token is configured.
    pub fn is_empty(&self) -> bool {
        self.digests.is_empty()
    }

    /// The role of a presented token, if it is one of ours. Constant time in the token and
    /// in which entry matches: every entry is compared.
    pub fn role_of(&self, presented: &str) -> Option<Role> {
        let d = digest(presented);
        let mut found = 0u8;
        for (stored, role) in &self.digests {
            found = u8::conditional_select(&found, &role.code(), stored.ct_eq(&d));
        }
        Role::from_code(found)
    }
}

/// Whether requests are authenticated.
#[derive(Debug, Clone)]
pub enum AuthMode {
    /// Every request but the open ones needs a token of an allowed role.
    Tokens(Arc<Tokens>),
    /// No authentication (loopback without tokens, or `--insecure-no-auth`).
    Open,
}

impl AuthMode {
    /// The mode for `tokens` on the address actually bound: refuses an unauthenticated
    /// non-loopback service unless `insecure` (see the module doc).
    pub fn decide(tokens: &Tokens, bound: SocketAddr, insecure: bool) -> anyhow::Result<Self> {
        if !tokens.is_empty() {
            return Ok(AuthMode::Tokens(Arc::new(tokens.clone())));
        }
        if insecure {
            tracing::warn!(%bound, "--insecure-no-auth: serving WITHOUT authentication");
            return Ok(AuthMode::Open);
        }
        if bound.ip().is_loopback() {
            tracing::warn!(%bound, "no tokens configured: serving without authentication, on loopback only");
            return Ok(AuthMode::Open);
        }
        anyhow::bail!(
            "refusing to serve {bound} without authentication: configure tokens \
             (--fleet-token-file/--admin-token-file/--viewer-token-file or \
             EMS_FLEET_TOKENS/EMS_ADMIN_TOKENS/EMS_VIEWER_TOKENS), bind a loopback address, \
             or pass --insecure-no-auth"
        )
    }
}

/// The roles an endpoint admits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Access(&'static [Role]);

impl Access {
    /// Planning traffic of the buses: plan, predict, trip reports.
    pub const FLEET: Access = Access(&[Role::Fleet, Role::Admin]);
    /// Catalogue reads a bus needs: routes and vehicle types.
    pub const CATALOGUE: Access = Access(&[Role::Fleet, Role::Viewer, Role::Admin]);
    /// Observation: plan log, trip reports, models, metrics.
    pub const OBSERVE: Access = Access(&[Role::Viewer, Role::Admin]);
    /// Changes to what plans are made with: routes, vehicle types, models.
    pub const ADMIN: Access = Access(&[Role::Admin]);

    fn admits(self, role: Role) -> bool {
        self.0.contains(&role)
    }

    fn names(self) -> String {
        self.0
            .iter()
            .map(|r| r.as_str())
            .collect::<Vec<_>>()
            .join(" or ")
    }
}

fn unauthorized(message: &str) -> Response {
    let mut resp = ApiError::unauthorized(message).into_response();
    resp.headers_mut()
        .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
    resp
}

/// The middleware of one group of endpoints: 401 without a valid token, 403 for a role the
/// group does not admit.
pub async fn require(
    State((mode, access)): State<(AuthMode, Access)>,
    req: Request,
    next: Next,
) -> Response {
    let AuthMode::Tokens(tokens) = &mode else {
        return next.run(req).await;
    };
    let Some(value) = req.headers().get(header::AUTHORIZATION) else {
        return unauthorized("a bearer token is required: `Authorization: Bearer TOKEN`");
    };
    let presented = value
        .to_str()
        .ok()
        .and_then(|v| {
            v.strip_prefix("Bearer ")
                .or_else(|| v.strip_prefix("bearer "))
        })
        .map(str::trim);
    let Some(presented) = presented else {
        return unauthorized("the Authorization header must be `Bearer TOKEN`");
    };
    match tokens.role_of(presented) {
        None => unauthorized("the bearer token is not valid"),
        Some(role) if access.admits(role) => next.run(req).await,
        Some(role) => ApiError::new(
            StatusCode::FORBIDDEN,
            "forbidden",
            format!(
                "a `{}` token may not do this: it needs {}",
                role.as_str(),
                access.names()
            ),
            None,
        )
        .into_response(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_map_to_their_role_and_nothing_else_does() {
        let mut t = Tokens::default();
        t.add_list(Role::Fleet, "f1, f2,");
        t.add(Role::Admin, "a1\n");
        assert_eq!(t.role_of("f2"), Some(Role::Fleet));
        assert_eq!(t.role_of("a1"), Some(Role::Admin));
        assert_eq!(t.role_of("f3"), None);
        assert_eq!(t.role_of(""), None);
        assert_eq!(format!("{t:?}"), "Tokens { fleet: 2, admin: 1, viewer: 0 }");
    }

    #[test]
    fn no_tokens_is_allowed_only_on_loopback_or_when_insecure() {
        let none = Tokens::default();
        let lo: SocketAddr = "127.0.0.1:8080".parse().unwrap();
        let any: SocketAddr = "0.0.0.0:8080".parse().unwrap();
        assert!(matches!(
            AuthMode::decide(&none, lo, false),
            Ok(AuthMode::Open)
        ));
        let e = AuthMode::decide(&none, any, false).unwrap_err().to_string();
        assert!(
            e.contains("--insecure-no-auth") && e.contains("EMS_FLEET_TOKENS"),
            "{e}"
        );
        assert!(matches!(
            AuthMode::decide(&none, any, true),
            Ok(AuthMode::Open)
        ));
        let mut t = Tokens::default();
        t.add(Role::Viewer, "v");
        assert!(matches!(
            AuthMode::decide(&t, any, false),
            Ok(AuthMode::Tokens(_))
        ));
    }

    #[test]
    fn a_token_file_without_tokens_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t");
        std::fs::write(&path, "# comment\n\n").unwrap();
        let mut t = Tokens::default();
        assert!(t.add_file(Role::Admin, &path).is_err());
        std::fs::write(&path, "# comment\nsecret-1\n  secret-2  \n").unwrap();
        t.add_file(Role::Admin, &path).unwrap();
        assert_eq!(t.role_of("secret-2"), Some(Role::Admin));
    }
}
