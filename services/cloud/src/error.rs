//! The one error type of the HTTP layer, [`ApiError`], and the JSON extractor
//! [`ApiJson`] whose rejections become `{"error": {"code", "message", "field"}}`
//! answers instead of axum's plain-text ones.
//!
//! A message never carries more than a short prefix of what the client sent ([`echo`],
//! [`clip_quoted`]): a 1 MB route id is answered with its first 64 characters and `…`.

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{FromRequest, Request};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use ems_api::{ErrorBody, ErrorDetail};

/// An answer other than success: status, stable code, message, blamed field.
#[derive(Debug, Clone, PartialEq)]
pub struct ApiError {
    pub status: StatusCode,
    pub code: &'static str,
    pub message: String,
    pub field: Option<String>,
    /// Seconds for a `Retry-After` header (503 answers).
    pub retry_after_s: Option<u32>,
}

/// Most characters of client input repeated in a message.
pub const ECHO_CHARS: usize = 64;

/// Longest message of an error answer, characters (a last bound, after [`echo`]).
const MAX_MESSAGE_CHARS: usize = 512;

/// `text` for a message: at most [`ECHO_CHARS`] characters, then `…`.
pub fn echo(text: &str) -> String {
    if text.chars().count() <= ECHO_CHARS {
        text.to_owned()
    } else {
        let mut s: String = text.chars().take(ECHO_CHARS).collect();
        s.push('…');
        s
    }
}

/// Shortens every quoted part (between `"…"` or `` `…` ``) of a parser's message with
/// [`echo`]: serde quotes the offending input (an unknown variant, a string of the wrong type).
pub fn clip_quoted(message: &str) -> String {
    let mut out = String::with_capacity(message.len().min(1024));
    let mut quoted = String::new();
    let mut open: Option<char> = None;
    for c in message.chars() {
        match open {
            Some(q) if c == q => {
                out.push_str(&echo(&quoted));
                out.push(c);
                quoted.clear();
                open = None;
            }
            Some(_) => quoted.push(c),
            None => {
                out.push(c);
                if c == '"' || c == '`' {
                    open = Some(c);
                }
            }
        }
    }
    out.push_str(&echo(&quoted));
    out
}

impl ApiError {
    /// An error answer: status, stable code, message, blamed field.
    pub fn new(
        status: StatusCode,
        code: &'static str,
        message: impl Into<String>,
        field: Option<&str>,
    ) -> Self {
        Self {
            status,
            code,
            message: message.into(),
            field: field.map(str::to_owned),
            retry_after_s: None,
        }
    }

    /// 422: a field is present and well-typed but its value is not acceptable.
    pub fn invalid(field: &str, message: impl Into<String>) -> Self {
        Self::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_value",
            message,
            Some(field),
        )
    }

    /// 422: a number outside its range (or not finite).
    pub fn out_of_range(field: &str, message: impl Into<String>) -> Self {
        Self::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "out_of_range",
            message,
            Some(field),
        )
    }

    /// 404: no such route.
    pub fn unknown_route(field: Option<&str>, id: &str) -> Self {
        Self::new(
            StatusCode::NOT_FOUND,
            "unknown_route",
            format!("route `{}` is not known (see GET /v1/routes)", echo(id)),
            field,
        )
    }

    /// 404: no such endpoint.
    pub fn not_found(path: &str) -> Self {
        Self::new(
            StatusCode::NOT_FOUND,
            "not_found",
            format!("no endpoint at `{}`", echo(path)),
            None,
        )
    }

    /// 404: no such vehicle type.
    pub fn unknown_vehicle_type(field: Option<&str>, name: &str) -> Self {
        Self::new(
            StatusCode::NOT_FOUND,
            "unknown_vehicle_type",
            format!(
                "vehicle type `{}` is not known (see GET /v1/vehicle-types)",
                echo(name)
            ),
            field,
        )
    }

    /// 401: no valid bearer token.
    pub fn unauthorized(message: &str) -> Self {
        Self::new(StatusCode::UNAUTHORIZED, "unauthorized", message, None)
    }

    /// The answer to a store failure: the caller's (bounds, conflicts, missing entries) as
    /// 4xx, the database's as 503 + Retry-After (logged; the client may retry).
    pub fn from_store(e: ems_store::StoreError, field: Option<&str>) -> Self {
        use ems_store::StoreError as E;
        match e {
            e @ E::LimitExceeded { .. } => Self::new(
                StatusCode::CONFLICT,
                "limit_exceeded",
                format!("{e} (see --max-routes, --max-route-mb, --max-vehicle-types)"),
                field,
            ),
            E::Conflict(m) => Self::new(StatusCode::CONFLICT, "conflict", m, field),
            E::NotFound(m) => Self::new(StatusCode::NOT_FOUND, "not_found", m, field),
            e => {
                tracing::error!(error = %e, "store failure");
                let mut err = Self::new(
                    StatusCode::SERVICE_UNAVAILABLE,
                    "store_unavailable",
                    "the store did not complete the write or read: retry later",
                    None,
                );
                err.retry_after_s = Some(1);
                err
            }
        }
    }

    /// 503: too many solves pending; retry soon.
    pub fn overloaded(queue_bound: usize) -> Self {
        let mut e = Self::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "overloaded",
            format!("{queue_bound} DP solve(s) already pending: retry later"),
            None,
        );
        e.retry_after_s = Some(1);
        e
    }

    /// 503: the solve would finish after the client's deadline ([`crate::admission`]).
    pub fn too_late(refusal: crate::admission::Refusal, budget_s: f64) -> Self {
        let finish = if refusal.expected_finish_s.is_finite() {
            format!("would finish in ~{:.0} ms", refusal.expected_finish_s * 1e3)
        } else {
            "cannot start at once and no solve time is measured yet".to_owned()
        };
        let mut e = Self::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "overloaded",
            format!(
                "the DP solve {finish}, after the deadline of {:.0} ms: retry later",
                budget_s * 1e3
            ),
            None,
        );
        // Whole seconds, at least 1: a worker is expected to be free by then.
        e.retry_after_s = Some(refusal.retry_after_s.ceil().clamp(1.0, 3600.0) as u32);
        e
    }

    /// 503: the solve waited in the queue past the client's deadline and was dropped.
    pub fn deadline_in_queue() -> Self {
        let mut e = Self::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "overloaded",
            "the deadline passed before a DP worker was free: retry later",
            None,
        );
        e.retry_after_s = Some(1);
        e
    }

    /// 400: a request header is malformed.
    pub fn bad_header(name: &str, reason: impl Into<String>) -> Self {
        Self::new(
            StatusCode::BAD_REQUEST,
            "bad_header",
            format!("header `{name}`: {}", reason.into()),
            Some(name),
        )
    }

    /// 503: the PLF model is still being trained or loaded.
    pub fn not_ready() -> Self {
        let mut e = Self::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "not_ready",
            "the PLF model is not ready yet (see /readyz)",
            None,
        );
        e.retry_after_s = Some(1);
        e
    }

    /// 504: the request's deadline passed.
    pub fn deadline(ms: u64) -> Self {
        let mut e = Self::new(
            StatusCode::GATEWAY_TIMEOUT,
            "deadline_exceeded",
            format!("no answer within {ms} ms"),
            None,
        );
        e.retry_after_s = Some(1);
        e
    }

    /// 500: a bug; never caused by input.
    pub fn internal(message: impl Into<String>) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", message, None)
    }

    /// 400: the body is not what the endpoint reads.
    pub fn bad_body(
        status: StatusCode,
        code: &'static str,
        message: impl Into<String>,
        field: Option<String>,
    ) -> Self {
        Self {
            status,
            code,
            message: message.into(),
            field,
            retry_after_s: None,
        }
    }

    /// A body that could not be read: 413 beyond the body limit, else 400.
    pub fn from_bytes_rejection(r: BytesRejection) -> Self {
        let status = r.status();
        let code = if status == StatusCode::PAYLOAD_TOO_LARGE {
            "body_too_large"
        } else {
            "bad_body"
        };
        Self::bad_body(status, code, r.body_text(), None)
    }

    /// A JSON body that does not deserialise: syntax errors 400, type and missing-field
    /// errors 422 naming the field (its path, e.g. `times[1]`, from `serde_path_to_error`).
    pub fn from_json_error(e: serde_path_to_error::Error<serde_json::Error>) -> Self {
        let inner = e.inner();
        if inner.is_syntax() || inner.is_eof() {
            return Self::bad_body(
                StatusCode::BAD_REQUEST,
                "malformed_json",
                clip_quoted(&inner.to_string()),
                None,
            );
        }
        let path = e.path().to_string();
        let field = if path.is_empty() || path == "." {
            // A missing or unknown field is reported on the object that lacks (or has) it;
            // serde names the field in its message (`Error::missing_field`/`unknown_field`).
            named_field(&inner.to_string())
        } else if let Some(missing) = missing_field(&inner.to_string()) {
            // A field missing from a nested object: the path ends at that object.
            Some(format!("{path}.{missing}"))
        } else {
            Some(path)
        };
        let field = field.map(|f| echo(&f));
        let message = match &field {
            Some(f) => format!("{f}: {}", clip_quoted(&inner.to_string())),
            None => clip_quoted(&inner.to_string()),
        };
        Self::bad_body(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_json_data",
            message,
            field,
        )
    }
}

/// The field of serde's `missing field `x`` message.
fn missing_field(text: &str) -> Option<String> {
    let marker = "missing field `";
    let rest = &text[text.find(marker)? + marker.len()..];
    Some(rest[..rest.find('`')?].to_owned())
}

/// The field of serde's `missing field `x`` / `unknown field `x`` messages.
fn named_field(text: &str) -> Option<String> {
    ["missing field `", "unknown field `"]
        .iter()
        .find_map(|marker| {
            let rest = &text[text.find(marker)? + marker.len()..];
            Some(rest[..rest.find('`')?].to_owned())
        })
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let message = if self.message.chars().count() > MAX_MESSAGE_CHARS {
            let mut m: String = self.message.chars().take(MAX_MESSAGE_CHARS).collect();
            m.push('…');
            m
        } else {
            self.message
        };
        let body = ErrorBody {
            error: ErrorDetail {
                code: self.code.to_owned(),
                message,
                field: self.field,
            },
        };
        let mut resp = (self.status, axum::Json(body)).into_response();
        if let Some(s) = self.retry_after_s {
            resp.headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(s));
        }
        resp
    }
}

/// A JSON request body with [`ApiError`] rejections: 415 unless the content type is JSON,
/// 413 beyond the body limit, 400 for malformed JSON, 422 naming the field for the rest.
#[derive(Debug, Clone, Copy, Default)]
pub struct ApiJson<T>(pub T);

impl<S, T> FromRequest<S> for ApiJson<T>
where
    T: serde::de::DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let json = req
            .headers()
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.parse::<mime::Mime>().ok())
            .is_some_and(|m| {
                m.type_() == "application"
                    && (m.subtype() == "json" || m.suffix().is_some_and(|s| s == "json"))
            });
        if !json {
            return Err(ApiError::bad_body(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "unsupported_media_type",
                "expected `Content-Type: application/json`",
                None,
            ));
        }
        let body = Bytes::from_request(req, state)
            .await
            .map_err(ApiError::from_bytes_rejection)?;
        parse_json(&body).map(ApiJson)
    }
}

/// Deserialises a whole JSON body (nothing may follow the value), with [`ApiError`]s that
/// name the field.
pub fn parse_json<T: serde::de::DeserializeOwned>(body: &[u8]) -> Result<T, ApiError> {
    let mut de = serde_json::Deserializer::from_slice(body);
    let value = serde_path_to_error::deserialize(&mut de).map_err(ApiError::from_json_error)?;
    de.end().map_err(|e| {
        ApiError::bad_body(
            StatusCode::BAD_REQUEST,
            "malformed_json",
            e.to_string(),
            None,
        )
    })?;
    Ok(value)
}

impl<T: serde::Serialize> IntoResponse for ApiJson<T> {
    fn into_response(self) -> Response {
        axum::Json(self.0).into_response()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Probe {
        soc_sc: f64,
        times: Vec<String>,
    }

    fn reject(text: &str) -> ApiError {
        let mut de = serde_json::Deserializer::from_str(text);
        let e = serde_path_to_error::deserialize::<_, Probe>(&mut de).unwrap_err();
        ApiError::from_json_error(e)
    }

    #[test]
    fn messages_repeat_only_a_short_prefix_of_the_input() {
        let long = "x".repeat(10_000);
        assert_eq!(echo(&long).chars().count(), ECHO_CHARS + 1);
        let e = reject(&format!(r#"{{"soc_sc": "{long}", "times": []}}"#));
        assert!(e.message.len() < 300, "{}", e.message);
        assert_eq!(clip_quoted("a `b` c"), "a `b` c");
        let e = ApiError::unknown_route(None, &long);
        assert!(e.message.len() < 200);
    }

    #[test]
    fn the_blamed_field_is_the_path_serde_reached() {
        let e = reject(r#"{"soc_sc": 0.8, "times": ["a", 7]}"#);
        assert_eq!(
            (e.status, e.field.as_deref()),
            (StatusCode::UNPROCESSABLE_ENTITY, Some("times[1]"))
        );
        assert_eq!(
            reject(r#"{"soc_sc": "x", "times": []}"#).field.as_deref(),
            Some("soc_sc")
        );
        assert_eq!(reject(r#"{"times": []}"#).field.as_deref(), Some("soc_sc"));
        assert_eq!(
            reject(r#"{"soc_sc": 1, "times": [], "socsc": 1}"#)
                .field
                .as_deref(),
            Some("socsc")
        );
        let e = reject(r#"{"soc_sc": "#);
        assert_eq!(
            (e.status, e.code),
            (StatusCode::BAD_REQUEST, "malformed_json")
        );
    }
}
