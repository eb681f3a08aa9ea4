//! The rules every request passes before a handler sees it, against a web page in the
//! operator's browser driving the station:
//!
//! * `Host` names this station: the listen address, `localhost`/`127.0.0.1`/`[::1]`, or
//!   a name in `allowed_hosts`, with the port it listens on. A page on another name
//!   that rebinds its DNS to this address is refused (403).
//! * A request with an `Origin` comes from the console itself (the origin is the
//!   `Host` it asked) or from an origin in `allowed_origins`, which gets the CORS headers;
//!   any other is refused (403). Browsers send `Origin` on every cross-origin `fetch` and
//!   on every form POST.
//! * A body is JSON: `Content-Type: application/json` (415 otherwise), so a plain HTML
//!   form or a "simple" cross-origin request cannot carry one.

use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::{header, HeaderMap, HeaderValue, Method, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::http::ApiError;

/// What a request may name as its host and origin.
#[derive(Debug, Clone)]
pub struct Guard {
    /// The port the daemon listens on.
    port: u16,
    /// Host names (lower case, without port) that name this station.
    hosts: Vec<String>,
    /// Origins (`scheme://host[:port]`, lower case) allowed to call the API from a page.
    origins: Vec<String>,
}

/// `ip` as a `Host` header writes it (IPv6 in brackets).
fn host_of_ip(ip: IpAddr) -> String {
    match ip {
        IpAddr::V4(v4) => v4.to_string(),
        IpAddr::V6(v6) => format!("[{v6}]"),
    }
}

/// Split `host[:port]` (IPv6 in brackets) into the lower-case host and the port.
fn split_host(value: &str) -> Option<(String, Option<u16>)> {
    let v = value.trim().to_ascii_lowercase();
    let (host, port) = if let Some(rest) = v.strip_prefix('[') {
        let (inside, after) = rest.split_once(']')?;
        let port = match after.strip_prefix(':') {
            Some(p) => Some(p.parse().ok()?),
            None if after.is_empty() => None,
            None => return None,
        };
        (format!("[{inside}]"), port)
    } else {
        match v.rsplit_once(':') {
            Some((h, p)) => (h.to_string(), Some(p.parse().ok()?)),
            None => (v.clone(), None),
        }
    };
    (!host.is_empty()).then_some((host, port))
}

/// Whether the request carries a body (a length above zero, or a chunked one).
fn has_body(headers: &HeaderMap) -> bool {
    let length = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim().parse::<u64>().ok());
    length.is_some_and(|n| n > 0) || headers.contains_key(header::TRANSFER_ENCODING)
}

/// Whether a `Content-Type` value is JSON (`application/json`, parameters allowed).
pub fn is_json(headers: &HeaderMap) -> bool {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .is_some_and(|m| m.trim().eq_ignore_ascii_case("application/json"))
}

/// The 415 refusal of a body that is not JSON.
pub fn not_json(headers: &HeaderMap) -> ApiError {
    let got = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("none");
    ApiError(
        StatusCode::UNSUPPORTED_MEDIA_TYPE,
        format!("request bodies must be JSON sent with Content-Type: application/json (got {got:?})"),
    )
}

impl Guard {
    /// The rules for a daemon bound to `bound`, with the station file's extra host
    /// names and allowed origins.
    pub fn new(bound: SocketAddr, allowed_hosts: &[String], allowed_origins: &[String]) -> Self {
        let mut hosts: Vec<String> = ["localhost", "127.0.0.1", "[::1]"].map(String::from).to_vec();
        if !bound.ip().is_unspecified() {
            hosts.push(host_of_ip(bound.ip()));
        }
        hosts.extend(allowed_hosts.iter().map(|h| h.trim().to_ascii_lowercase()));
        let origins = allowed_origins
            .iter()
            .map(|o| o.trim().trim_end_matches('/').to_ascii_lowercase())
            .collect();
        Self {
            port: bound.port(),
            hosts,
            origins,
        }
    }

    /// Check `Host`: one of the station's names, at its port (or none, meaning 80).
    fn check_host(&self, headers: &HeaderMap) -> Result<String, ApiError> {
        let refuse = |what: String| {
            ApiError(
                StatusCode::FORBIDDEN,
                format!(
                    "{what}: requests must name this station as Host ({}, at port {}); add other names to `allowed_hosts` in the station file",
                    self.hosts.join(", "),
                    self.port
                ),
            )
        };
        let value = headers
            .get(header::HOST)
            .and_then(|v| v.to_str().ok())
            .ok_or_else(|| refuse("no Host header".into()))?;
        let (host, port) = split_host(value).ok_or_else(|| refuse(format!("Host {value:?} is malformed")))?;
        if !self.hosts.contains(&host) || port.unwrap_or(80) != self.port {
            return Err(refuse(format!("Host {value:?} is not this station")));
        }
        Ok(value.trim().to_ascii_lowercase())
    }

    /// Check `Origin` against the `Host` the request named and the allowed origins;
    /// `Some(origin)` when it is an allowed other origin (which gets CORS headers).
    fn check_origin(&self, headers: &HeaderMap, host: &str) -> Result<Option<HeaderValue>, ApiError> {
        let Some(value) = headers.get(header::ORIGIN) else {
            return Ok(None);
        };
        let origin = value.to_str().unwrap_or_default().trim().to_ascii_lowercase();
        let same = origin
            .strip_prefix("http://")
            .or_else(|| origin.strip_prefix("https://"))
            .is_some_and(|h| h == host);
        if same {
            return Ok(None);
        }
        if self.origins.contains(&origin) {
            return Ok(Some(value.clone()));
        }
        Err(ApiError(
            StatusCode::FORBIDDEN,
            format!(
                "cross-origin request from {origin:?} refused: only the console's own origin may call the API{}",
                if self.origins.is_empty() {
                    "; allow others with `allowed_origins` in the station file".to_string()
                } else {
                    format!(" and {}", self.origins.join(", "))
                }
            ),
        ))
    }
}

fn cors(res: &mut Response, origin: HeaderValue) {
    let h = res.headers_mut();
    h.insert(header::ACCESS_CONTROL_ALLOW_ORIGIN, origin);
    h.insert(header::VARY, HeaderValue::from_static("Origin"));
}

/// The middleware: refuse a request that breaks a rule, answer an allowed origin's
/// preflight, and add CORS headers to its responses.
pub async fn check(State(g): State<Arc<Guard>>, req: Request, next: Next) -> Response {
    let headers = req.headers();
    let host = match g.check_host(headers) {
        Ok(h) => h,
        Err(e) => return e.into_response(),
    };
    let allowed_other = match g.check_origin(headers, &host) {
        Ok(o) => o,
        Err(e) => return e.into_response(),
    };
    if req.method() == Method::OPTIONS {
        if let Some(origin) = allowed_other {
            let mut res = StatusCode::NO_CONTENT.into_response();
            cors(&mut res, origin);
            let h = res.headers_mut();
            h.insert(
                header::ACCESS_CONTROL_ALLOW_METHODS,
                HeaderValue::from_static("GET, POST"),
            );
            h.insert(
                header::ACCESS_CONTROL_ALLOW_HEADERS,
                HeaderValue::from_static("authorization, content-type, last-event-id"),
            );
            h.insert(header::ACCESS_CONTROL_MAX_AGE, HeaderValue::from_static("600"));
            return res;
        }
    }
    if has_body(headers) && !is_json(headers) {
        return not_json(headers).into_response();
    }
    let mut res = next.run(req).await;
    if let Some(origin) = allowed_other {
        cors(&mut res, origin);
    }
    res
}

#[cfg(test)]
mod tests {
    use super::*;

    fn headers(pairs: &[(&'static str, &'static str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.insert(*k, HeaderValue::from_static(v));
        }
        h
    }

    fn guard() -> Guard {
        Guard::new(
            "0.0.0.0:7878".parse().unwrap(),
            &["Station.lab".into()],
            &["https://viewer.lab/".into()],
        )
    }

    #[test]
    fn hosts_are_the_station_names_at_its_port() {
        let g = guard();
        for ok in ["localhost:7878", "127.0.0.1:7878", "[::1]:7878", "STATION.lab:7878"] {
            assert!(g.check_host(&headers(&[("host", ok)])).is_ok(), "{ok}");
        }
        for bad in [
            "evil.example:7878",
            "localhost:7879",
            "localhost",
            "0.0.0.0:7878",
            "[::1",
            "",
        ] {
            let e = g.check_host(&headers(&[("host", bad)])).unwrap_err();
            assert_eq!(e.0, StatusCode::FORBIDDEN, "{bad}");
            assert!(e.1.contains("allowed_hosts"), "{}", e.1);
        }
        assert!(g.check_host(&HeaderMap::new()).is_err());
        let bound = Guard::new("10.1.2.3:80".parse().unwrap(), &[], &[]);
        assert!(bound.check_host(&headers(&[("host", "10.1.2.3")])).is_ok());
    }

    #[test]
    fn origins_are_the_console_or_allowed_ones() {
        let g = guard();
        let h = "localhost:7878";
        assert_eq!(g.check_origin(&HeaderMap::new(), h).unwrap(), None);
        assert_eq!(
            g.check_origin(&headers(&[("origin", "http://localhost:7878")]), h)
                .unwrap(),
            None
        );
        assert!(g
            .check_origin(&headers(&[("origin", "https://viewer.lab")]), h)
            .unwrap()
            .is_some());
        let e = g
            .check_origin(&headers(&[("origin", "http://evil.example")]), h)
            .unwrap_err();
        assert!(
            e.1.contains("cross-origin request from \"http://evil.example\" refused"),
            "{}",
            e.1
        );
        // The console's origin on another port is another origin.
        assert!(g
            .check_origin(&headers(&[("origin", "http://localhost:9999")]), h)
            .is_err());
        assert!(g.check_origin(&headers(&[("origin", "null")]), h).is_err());
    }

    #[test]
    fn json_content_types() {
        assert!(is_json(&headers(&[("content-type", "application/json")])));
        assert!(is_json(&headers(&[(
            "content-type",
            "Application/JSON; charset=utf-8"
        )])));
        assert!(!is_json(&headers(&[("content-type", "text/plain")])));
        assert!(!is_json(&HeaderMap::new()));
        assert!(has_body(&headers(&[("content-length", "2")])));
        assert!(!has_body(&headers(&[("content-length", "0")])));
    }
}
