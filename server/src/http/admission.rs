//! The one gate of every WebSocket upgrade (`/ws` and `/ws/video`), as an
//! extractor: the `Origin` check, then the route's [`Room`] (its client cap),
//! then the optional `?token=` under the wrong-token throttle. Every
//! refusal is an [`ApiError`], so it answers like any REST refusal.
//!
//! A route lists its own `Query` and the `WebSocketUpgrade` before this
//! extractor: a malformed query or a request that is no upgrade is refused
//! by those first, and a wrong token on such a request is never counted.

use std::marker::PhantomData;
use std::net::IpAddr;

use axum::extract::{FromRef, FromRequestParts, Query};
use axum::http::request::Parts;
use serde::Deserialize;

use crate::http::auth::{Access, peer_of};
use crate::http::error::ApiError;

/// Whether a route's cap has room for one more client, checked after the
/// origin and before the token (a full server does not count guesses).
pub trait Room<S> {
    /// `Err` (503) when the route is full.
    fn check(state: &S) -> Result<(), ApiError>;
}

/// A route whose cap is taken later (`/ws/video`: the token decides who makes room).
pub struct AnyRoom;

impl<S> Room<S> for AnyRoom {
    fn check(_: &S) -> Result<(), ApiError> {
        Ok(())
    }
}

/// What the upgrade's token says about the client.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Credential {
    /// No operator token is set: everyone may command.
    NotRequired,
    /// A token is set and none was given: read-only (until `/ws`'s `auth` message).
    Absent,
    /// A token is set and the right one was given.
    Verified,
}

/// An admitted upgrade: the client's address and what its token says.
pub struct Admission<R = AnyRoom> {
    /// The client's address (absent in `oneshot` tests).
    pub peer: Option<IpAddr>,
    /// What the `?token=` said.
    pub credential: Credential,
    room: PhantomData<R>,
}

/// `?token=` (the routes' own queries hold more).
#[derive(Deserialize)]
struct TokenQuery {
    token: Option<String>,
}

impl<S, R> FromRequestParts<S> for Admission<R>
where
    Access: FromRef<S>,
    R: Room<S>,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        let access = Access::from_ref(state);
        access
            .origin_allowed(&parts.headers)
            .map_err(ApiError::Forbidden)?;
        R::check(state)?;
        let peer = peer_of(&parts.extensions);
        // The route's own `Query` has parsed this query already.
        let given = Query::<TokenQuery>::try_from_uri(&parts.uri)
            .ok()
            .and_then(|q| q.0.token);
        let credential = match (access.token_required(), given) {
            (false, _) => Credential::NotRequired,
            (true, None) => Credential::Absent,
            (true, Some(given)) => {
                access.verify_token(peer, Some(&given))?;
                Credential::Verified
            }
        };
        Ok(Self {
            peer,
            credential,
            room: PhantomData,
        })
    }
}
