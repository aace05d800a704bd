//! What a web page of another site must not make a browser do here: the checks against
//! cross-site requests and DNS rebinding, which hold with a token or without.
//!
//! - `Host` must name this server ([`Hosts`]): a page whose own name was made to resolve
//!   to this address (DNS rebinding) sends that name, and gets 403;
//! - `Origin`, when there is one (a browser sends it with every POST and every
//!   cross-origin fetch), must be this server's own, `http://` or `https://` then the
//!   request's `Host`: else 403, `null` included;
//! - a request that changes something (a POST) must say `Content-Type: application/toml`
//!   or `application/json`: a form can send only `text/plain`, urlencoded or multipart
//!   bodies, and a script of another site any other type only after a preflight
//!   (`OPTIONS`), which this server does not grant: else 415.

use std::net::{IpAddr, SocketAddr};

use axum::extract::Request;
use axum::http::{StatusCode, header};

/// The content types a POST may have.
pub const POST_TYPES: [&str; 2] = ["application/toml", "application/json"];

/// The names `Host` may give.
#[derive(Debug, Clone)]
pub struct Hosts {
    /// The address bound; `None`: every address (any IP address is then this server's).
    ip: Option<IpAddr>,
    /// `localhost` is this server too (bound to a loopback address, or to every address).
    localhost: bool,
    /// The names given with `--allowed-host`, in lower case.
    names: Vec<String>,
}

impl Hosts {
    /// The hosts of a server bound to `bind`, and `names`.
    pub fn new(bind: SocketAddr, names: &[String]) -> Hosts {
        let ip = bind.ip();
        Hosts {
            ip: (!ip.is_unspecified()).then_some(ip),
            localhost: ip.is_loopback() || ip.is_unspecified(),
            names: names.iter().map(|n| n.to_ascii_lowercase()).collect(),
        }
    }

    /// Whether `host` (a `Host` header: a name or an address, and a port or none) is this
    /// server. The port is not checked: a rebinding page uses this server's own.
    pub fn allows(&self, host: &str) -> bool {
        let name = match host.strip_prefix('[') {
            Some(v6) => v6.split(']').next().unwrap_or(""),
            None => host
                .rsplit_once(':')
                .map_or(host, |(name, port)| if port.bytes().all(|b| b.is_ascii_digit()) { name } else { host }),
        };
        match name.parse::<IpAddr>() {
            Ok(ip) => self.ip.is_none_or(|bound| bound == ip),
            Err(_) => {
                let name = name.to_ascii_lowercase();
                (self.localhost && name == "localhost") || self.names.contains(&name)
            }
        }
    }
}

/// Check `Host` and `Origin`: the status and message of a refusal.
pub fn check_site(hosts: &Hosts, req: &Request) -> Result<(), (StatusCode, String)> {
    let header = |name| req.headers().get(name).map(|v| v.to_str().unwrap_or("\u{fffd}"));
    let host = header(header::HOST).or_else(|| req.uri().authority().map(|a| a.as_str())).unwrap_or("");
    if !hosts.allows(host) {
        return Err((
            StatusCode::FORBIDDEN,
            format!(
                "Host {host:?} is not this server: use its address, or start it with --allowed-host NAME for a name"
            ),
        ));
    }
    if let Some(origin) = header(header::ORIGIN) {
        let own = ["http://", "https://"]
            .iter()
            .any(|scheme| origin.strip_prefix(scheme).is_some_and(|rest| rest.eq_ignore_ascii_case(host)));
        if !own {
            return Err((
                StatusCode::FORBIDDEN,
                format!(
                    "a request from another site (Origin {origin:?}) is refused: this server answers its own page only"
                ),
            ));
        }
    }
    Ok(())
}

/// Check that a POST says one of [`POST_TYPES`].
pub fn check_content_type(req: &Request) -> Result<(), (StatusCode, String)> {
    if req.method().is_safe() {
        return Ok(());
    }
    let given = req.headers().get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).unwrap_or("");
    let essence = given.split(';').next().unwrap_or("").trim().to_ascii_lowercase();
    if POST_TYPES.contains(&essence.as_str()) {
        return Ok(());
    }
    Err((
        StatusCode::UNSUPPORTED_MEDIA_TYPE,
        format!(
            "Content-Type {given:?} is refused: a POST says `Content-Type: application/toml` (a study or tune file) or \
             `application/json`, which no form of another site can send"
        ),
    ))
}
