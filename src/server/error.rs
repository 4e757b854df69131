//! The one table of API errors: every status and stable `snake_case` code the server answers
//! with, and the JSON body `{"success": false, "error", "code", "request_id"}`.
//!
//! A 5xx body never carries internals: [`ApiError::into_response`] replaces the message of
//! every 5xx with the table's fixed text; the detail only goes to the log.

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};

use super::dto::ErrorBody;

macro_rules! error_table {
    ($( $(#[$doc:meta])* $variant:ident => ($status:expr, $code:literal, $public:literal) ),* $(,)?) => {
        /// Every error the API answers with. The code string is stable: clients may match on it.
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
        pub enum ErrorCode {
            $( $(#[$doc])* $variant, )*
        }

        impl ErrorCode {
            /// Every code, in table order.
            pub const ALL: &'static [ErrorCode] = &[$(ErrorCode::$variant),*];

            /// HTTP status of this code.
            pub fn status(self) -> StatusCode {
                match self { $(ErrorCode::$variant => $status,)* }
            }

            /// The stable `snake_case` code.
            pub fn as_str(self) -> &'static str {
                match self { $(ErrorCode::$variant => $code,)* }
            }

            /// One-line description, used for the table in docs/api.md and as the fixed public text of
            /// 5xx errors.
            pub fn description(self) -> &'static str {
                match self { $(ErrorCode::$variant => $public,)* }
            }
        }
    };
}

error_table! {
    /// Malformed request that fits no narrower code (bad query string, bad path).
    BadRequest => (StatusCode::BAD_REQUEST, "bad_request", "the request is malformed"),
    /// A multipart body that cannot be parsed (no boundary, truncated, non-UTF-8 text part).
    InvalidMultipart => (StatusCode::BAD_REQUEST, "invalid_multipart", "the multipart/form-data body cannot be parsed"),
    /// A JSON body or `params` part that is not valid JSON of the documented shape.
    InvalidJson => (StatusCode::BAD_REQUEST, "invalid_json", "the JSON body or params part is invalid"),
    /// The required `image` part is absent.
    MissingImage => (StatusCode::BAD_REQUEST, "missing_image", "the `image` part is required"),
    /// A part or field was sent twice.
    DuplicatePart => (StatusCode::BAD_REQUEST, "duplicate_part", "a part was sent more than once"),
    /// A part the route does not know (POST /v1/detect rejects them; DeepStack ignores them).
    UnknownPart => (StatusCode::BAD_REQUEST, "unknown_part", "the body has a part this route does not take"),
    /// A parameter out of its range or of the wrong type (message names it and the range).
    InvalidParameter => (StatusCode::BAD_REQUEST, "invalid_parameter", "a parameter is out of range or of the wrong type"),
    /// `models` names a model that is not loaded.
    UnknownModel => (StatusCode::BAD_REQUEST, "unknown_model", "a requested model is not loaded"),
    /// The image cannot be decoded (truncated, empty, not an image).
    InvalidImage => (StatusCode::BAD_REQUEST, "invalid_image", "the image cannot be decoded"),
    /// Missing or wrong API key.
    Unauthorized => (StatusCode::UNAUTHORIZED, "unauthorized", "a valid API key is required"),
    /// No route at this path.
    NotFound => (StatusCode::NOT_FOUND, "not_found", "no such route"),
    /// No loaded model has this name.
    ModelNotFound => (StatusCode::NOT_FOUND, "model_not_found", "no loaded model has this name"),
    /// The route exists but not for this method.
    MethodNotAllowed => (StatusCode::METHOD_NOT_ALLOWED, "method_not_allowed", "the route does not take this method"),
    /// The body was not received within the body deadline (slow client).
    BodyTimeout => (StatusCode::REQUEST_TIMEOUT, "body_timeout", "the request body was not received in time"),
    /// The body is larger than `--max-body-bytes`.
    BodyTooLarge => (StatusCode::PAYLOAD_TOO_LARGE, "body_too_large", "the request body exceeds the size limit"),
    /// The image or depth has more pixels than `--max-pixels`.
    ImageTooLarge => (StatusCode::PAYLOAD_TOO_LARGE, "image_too_large", "the image exceeds the pixel limit"),
    /// The body's content type is neither multipart/form-data nor application/json.
    UnsupportedMediaType => (StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported_media_type", "the content type is not accepted here"),
    /// The depth map cannot be used with this image (size mismatch, wrong pixel type, no valid value).
    InvalidDepth => (StatusCode::UNPROCESSABLE_ENTITY, "invalid_depth", "the depth map cannot be used with this image"),
    /// A reload failed; the previous models stay loaded. The message names the file and field.
    ReloadFailed => (StatusCode::UNPROCESSABLE_ENTITY, "reload_failed", "the new models failed to load; the previous models stay loaded"),
    /// No compute slot became free within the admission wait. Retry after `Retry-After` seconds.
    Overloaded => (StatusCode::SERVICE_UNAVAILABLE, "overloaded", "the server is at capacity; retry later"),
    /// The request's deadline (`timeout_ms` or the server default) passed.
    DeadlineExceeded => (StatusCode::GATEWAY_TIMEOUT, "deadline_exceeded", "the request deadline passed before detection finished"),
    /// A bug: a panic in a job or an unexpected state. Details are only in the log.
    Internal => (StatusCode::INTERNAL_SERVER_ERROR, "internal", "internal server error"),
}

/// An error answer: a code from the table and a human message naming the field and the limit.
#[derive(Clone, Debug, PartialEq)]
pub struct ApiError {
    /// The table entry.
    pub code: ErrorCode,
    /// Human message; replaced by the table's fixed text for 5xx answers.
    pub message: String,
    /// Seconds for `Retry-After` (503 only).
    pub retry_after_s: Option<u32>,
}

impl ApiError {
    /// An error with a message.
    pub fn new(code: ErrorCode, message: impl Into<String>) -> ApiError {
        ApiError {
            code,
            message: message.into(),
            retry_after_s: None,
        }
    }

    /// An error whose message is the table's description.
    pub fn bare(code: ErrorCode) -> ApiError {
        ApiError::new(code, code.description())
    }

    /// Add a `Retry-After` header.
    pub fn retry_after(mut self, seconds: u32) -> ApiError {
        self.retry_after_s = Some(seconds);
        self
    }

    /// An internal error: `detail` goes to the log only.
    pub fn internal(detail: impl std::fmt::Display) -> ApiError {
        tracing::error!(detail = %detail, "internal error");
        ApiError::bare(ErrorCode::Internal)
    }

    /// The JSON body this error answers with.
    pub fn body(&self) -> ErrorBody {
        let status = self.code.status();
        let error = if status.is_server_error() {
            // Never leak internals in a 5xx.
            self.code.description().to_string()
        } else {
            self.message.clone()
        };
        ErrorBody {
            success: false,
            error,
            code: self.code.as_str().to_string(),
            request_id: super::context::current_request_id(),
        }
    }
}

impl std::fmt::Display for ApiError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.code.as_str(), self.message)
    }
}

impl std::error::Error for ApiError {}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = serde_json::to_vec(&self.body()).unwrap_or_else(|_| b"{}".to_vec());
        let mut resp = (self.code.status(), body).into_response();
        let h = resp.headers_mut();
        h.insert(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/json"),
        );
        if let Some(s) = self.retry_after_s {
            h.insert(header::RETRY_AFTER, HeaderValue::from(s));
        }
        resp.extensions_mut().insert(ErrorMarker(self.code));
        resp
    }
}

/// Set on every error response so the context middleware can count it by code.
#[derive(Clone, Copy, Debug)]
pub struct ErrorMarker(pub ErrorCode);

/// The error table as a Markdown table (for `docs/api.md`; a test keeps them in sync).
pub fn markdown_table() -> String {
    let mut s = String::from("| status | code | meaning |\n|---|---|---|\n");
    for c in ErrorCode::ALL {
        s.push_str(&format!(
            "| {} | `{}` | {} |\n",
            c.status().as_u16(),
            c.as_str(),
            c.description()
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn codes_are_unique_snake_case() {
        let mut seen = HashSet::new();
        for c in ErrorCode::ALL {
            assert!(seen.insert(c.as_str()), "duplicate {}", c.as_str());
            assert!(c
                .as_str()
                .chars()
                .all(|ch| ch.is_ascii_lowercase() || ch == '_'));
            assert!(c.status().is_client_error() || c.status().is_server_error());
        }
    }

    #[test]
    fn server_errors_hide_the_message() {
        let e = ApiError::new(ErrorCode::Internal, "secret path /etc/x");
        assert!(!e.body().error.contains("secret"));
        let e = ApiError::new(ErrorCode::InvalidParameter, "fx must be > 0");
        assert_eq!(e.body().error, "fx must be > 0");
    }
}
