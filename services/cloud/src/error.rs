//! The one error type of the HTTP layer, [`ApiError`], and the JSON extractor
//! [`ApiJson`] whose rejections become `{"error": {"code", "message", "field"}}`
//! answers instead of axum's plain-text ones.

use axum::extract::rejection::JsonRejection;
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

impl ApiError {
    fn new(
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
            format!("route `{id}` is not known (see GET /v1/routes)"),
            field,
        )
    }

    /// 404: no such endpoint.
    pub fn not_found(path: &str) -> Self {
        Self::new(
            StatusCode::NOT_FOUND,
            "not_found",
            format!("no endpoint at `{path}`"),
            None,
        )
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

    /// Maps axum's JSON rejection: syntax errors 400, type/missing-field errors 422
    /// (naming the field serde blamed), wrong content type 415, too large 413.
    pub fn from_json_rejection(rejection: JsonRejection) -> Self {
        let status = rejection.status();
        let text = rejection.body_text();
        let (code, field) = match &rejection {
            JsonRejection::JsonDataError(_) => ("invalid_json_data", blamed_field(&text)),
            JsonRejection::JsonSyntaxError(_) => ("malformed_json", None),
            JsonRejection::MissingJsonContentType(_) => ("unsupported_media_type", None),
            _ if status == StatusCode::PAYLOAD_TOO_LARGE => ("body_too_large", None),
            _ => ("bad_body", None),
        };
        Self::bad_body(status, code, text, field)
    }
}

/// The field a serde message names: `missing field `x``, `unknown field `x``,
/// or the `path: ...` prefix axum adds (serde_path_to_error).
fn blamed_field(text: &str) -> Option<String> {
    for marker in ["missing field `", "unknown field `"] {
        if let Some(i) = text.find(marker) {
            let rest = &text[i + marker.len()..];
            if let Some(j) = rest.find('`') {
                return Some(rest[..j].to_owned());
            }
        }
    }
    let rest = text.split_once("target type: ").map_or(text, |(_, r)| r);
    let (path, _) = rest.split_once(": ")?;
    let ok = !path.is_empty()
        && path
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "_.[]".contains(c));
    ok.then(|| path.to_owned())
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = ErrorBody {
            error: ErrorDetail {
                code: self.code.to_owned(),
                message: self.message,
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

/// `axum::Json` with [`ApiError`] rejections.
#[derive(Debug, Clone, Copy, Default)]
pub struct ApiJson<T>(pub T);

impl<S, T> FromRequest<S> for ApiJson<T>
where
    axum::Json<T>: FromRequest<S, Rejection = JsonRejection>,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        match axum::Json::<T>::from_request(req, state).await {
            Ok(axum::Json(v)) => Ok(ApiJson(v)),
            Err(rejection) => Err(ApiError::from_json_rejection(rejection)),
        }
    }
}

impl<T: serde::Serialize> IntoResponse for ApiJson<T> {
    fn into_response(self) -> Response {
        axum::Json(self.0).into_response()
    }
}

#[cfg(test)]
mod tests {
    use super::blamed_field;

    #[test]
    fn the_blamed_field_is_found_in_serde_messages() {
        assert_eq!(
            blamed_field("missing field `soc_sc` at line 1 column 9").as_deref(),
            Some("soc_sc")
        );
        assert_eq!(
            blamed_field("Failed to deserialize the JSON body into the target type: soh: invalid type: string").as_deref(),
            Some("soh")
        );
        assert_eq!(blamed_field("expected value at line 1 column 1"), None);
    }
}
