//! Random bytes and random headers into the request handler: it never panics, always answers
//! with a response that parses, and a malformed request leaves an open session as it was.

use proptest::prelude::*;
use quadnmpc_env::{AutoresetMode, EnvConfig};
use quadnmpc_server::protocol::{
    self, Call, ExpertId, Op, Request, RequestHeader, Status, REQUEST_HEADER_LEN,
};
use quadnmpc_server::sessions::Sessions;
use quadnmpc_server::Limits;
use serde_json::Value;

const CLIENT: u128 = 42;

fn request(h: RequestHeader, body: &[u8]) -> Vec<u8> {
    let mut h = h;
    h.set_client_id(CLIENT);
    h.body_len = body.len() as u64;
    let mut v = bytemuck::bytes_of(&h).to_vec();
    v.extend_from_slice(body);
    v
}

/// Process a request and return the response payload.
fn answer(s: &mut Sessions, payload: &[u8]) -> Vec<u8> {
    let plan = s.process(payload, &Value::Null);
    let mut out = vec![0u8; plan.len()];
    s.write(&plan, &mut out);
    out
}

/// A handler with one open, reset session of 2 envs; returns it and the session id.
fn with_session() -> (Sessions, u64) {
    let mut s = Sessions::new(Limits::default());
    let config = EnvConfig::default();
    let r = answer(
        &mut s,
        &typed(&Request::Open {
            config: &config,
            num_envs: 2,
        }),
    );
    let id = protocol::response_header(&r).unwrap().session;
    answer(
        &mut s,
        &typed(&Request::Reset {
            session: id,
            mask: None,
            seeds: &[],
        }),
    );
    (s, id)
}

/// A typed request as this client would send it.
fn typed(r: &Request<'_>) -> Vec<u8> {
    r.to_payload(CLIENT).unwrap()
}

fn observations(s: &mut Sessions, id: u64) -> Vec<f32> {
    let call = Call::Phase { i: 0 };
    let r = answer(
        s,
        &typed(&Request::Call {
            session: id,
            call: &call,
        }),
    );
    let hdr = protocol::response_header(&r).unwrap();
    protocol::step_view(&r, &hdr, 0).unwrap().obs.to_vec()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_get_a_bad_request(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
        let (mut s, id) = with_session();
        let before = observations(&mut s, id);
        let r = answer(&mut s, &bytes);
        let h = protocol::response_header(&r).unwrap();
        if bytes.len() < REQUEST_HEADER_LEN || bytes[..4] != *b"QNMP" {
            prop_assert_eq!(Status::from_code(h.status), Status::BadRequest);
        }
        prop_assert_eq!(observations(&mut s, id), before);
    }

    #[test]
    fn random_headers_and_bodies_never_panic(
        op in 0u16..14,
        session_offset in 0u64..3,
        count in prop_oneof![Just(0u32), 1u32..5, Just(u32::MAX)],
        flags in any::<u32>(),
        arg in prop_oneof![0u64..4, any::<u64>()],
        body in proptest::collection::vec(any::<u8>(), 0..200),
        lie in any::<bool>(),
    ) {
        let (mut s, id) = with_session();
        let before = observations(&mut s, id);
        let mut h = RequestHeader::new(Op::Ping);
        h.op = op;
        h.session = id + session_offset;
        h.count = count;
        h.flags = flags;
        h.arg = arg;
        let mut payload = request(h, &body);
        if lie {
            payload[56..64].copy_from_slice(&(body.len() as u64 + 1).to_ne_bytes());
        }
        let r = answer(&mut s, &payload);
        let hdr = protocol::response_header(&r).unwrap();
        let status = Status::from_code(hdr.status);
        // Only an op that succeeds on these bytes may change the session: a step of random
        // (finite) actions, a reset or a call. Any failure must leave it as it was.
        if status != Status::Ok {
            prop_assert_eq!(observations(&mut s, id), before);
            prop_assert!(status != Status::Internal, "internal error for op {}", op);
        }
    }

    #[test]
    fn random_typed_requests_never_panic_and_failures_change_nothing(
        which in 0usize..9,
        i in prop_oneof![0usize..3, Just(usize::MAX)],
        session_offset in prop_oneof![Just(0u64), 1u64..3],
        mask in proptest::collection::vec(any::<bool>(), 0..4),
        seed_env in 0u64..4,
        action in prop_oneof![-2f32..2.0, Just(f32::NAN), Just(f32::INFINITY)],
        actions_len in prop_oneof![Just(8usize), 0usize..12],
        state_len in prop_oneof![Just(12usize), 0usize..14],
        steps in prop_oneof![Just(None), (0u32..5).prop_map(Some)],
        expert in 0u64..3,
    ) {
        let (mut s, id) = with_session();
        let before = observations(&mut s, id);
        let session = id + session_offset;
        let expert = ExpertId::from_code(expert).unwrap();
        let actions = vec![action; actions_len];
        let seeds = [[seed_env, 7]];
        let call = match which % 5 {
            0 => Call::Params { i },
            1 => Call::Phase { i },
            2 => Call::SetState { i, state: vec![0.5; state_len] },
            3 => Call::SetAutoreset { mode: AutoresetMode::SameStep },
            _ => Call::SetMaxEpisodeSteps { steps },
        };
        let request = match which {
            0 => Request::Reset { session, mask: Some(&mask), seeds: &seeds },
            1 => Request::Step { session, actions: &actions, expert: None },
            2 => Request::Step { session, actions: &actions, expert: Some(expert) },
            3 => Request::Expert { session, expert, last: i == 0 },
            4..=7 => Request::Call { session, call: &call },
            _ => Request::Close { session: session + 1 },
        };
        let r = answer(&mut s, &typed(&request));
        let hdr = protocol::response_header(&r).unwrap();
        let status = Status::from_code(hdr.status);
        prop_assert!(status != Status::Internal && status != Status::BadRequest, "{:?}", request);
        if status != Status::Ok {
            prop_assert_eq!(observations(&mut s, id), before);
        }
    }
}

#[test]
fn limits_are_refused_with_limit_and_nothing_is_allocated() {
    let limits = Limits {
        max_envs_per_session: 8,
        max_total_envs: 10,
        max_sessions_per_client: 2,
        ..Limits::default()
    };
    let mut s = Sessions::new(limits);
    let config = EnvConfig::default();
    let open = |s: &mut Sessions, num_envs: usize| {
        let r = answer(
            s,
            &typed(&Request::Open {
                config: &config,
                num_envs,
            }),
        );
        Status::from_code(protocol::response_header(&r).unwrap().status)
    };
    assert_eq!(open(&mut s, 9), Status::Limit);
    assert_eq!(open(&mut s, 8), Status::Ok);
    assert_eq!(open(&mut s, 3), Status::Limit); // 11 > max_total_envs
    assert_eq!(open(&mut s, 2), Status::Ok);
    assert_eq!(open(&mut s, 1), Status::Limit); // max_sessions_per_client
    assert_eq!((s.len(), s.total_envs()), (2, 10));
    assert_eq!(s.drop_client(CLIENT), 2);
    assert_eq!((s.len(), s.total_envs()), (0, 0));
}
