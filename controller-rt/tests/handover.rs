//! The runner's side of the episode-record hand-over: when the link has no empty buffer for a
//! finished record, the record waits (intact) and so do new requests, which would record into the
//! same buffer; both go on once a buffer is back.

mod common;

use common::*;
use controller_rt::IoError;
use shared_types::link::Topic;
use shared_types::{ControllerMode, EpisodeEnd};

#[test]
fn a_record_without_a_free_buffer_waits_and_holds_back_new_requests() {
    let (mut r, mut intake, _clock) = runner(settings(SMALL));
    let mut plant = FakePlant::new(2);
    drive(&mut r, &mut plant, 5);
    intake.offer(&policy(1, TOKEN, |_, _| 1.0)).unwrap();
    r.io.requests.push_back(run_request(1, 0, 1, false));
    r.io.refuse_episodes = 30;
    let mut ticks = 0;
    while r.exec.counters().episodes == 0 {
        drive(&mut r, &mut plant, 1);
        ticks += 1;
        assert!(ticks < 1000, "the episode never ended");
    }
    // The episode ended on the last tick; its record could not be handed over.
    assert!(r.io.episodes.is_empty() && r.exec.pending_record().is_some());
    let (id, steps) = {
        let rec = r.exec.pending_record().unwrap();
        (rec.episode_id, rec.steps)
    };
    assert_eq!(steps, 10);
    // A new request meanwhile is not taken: the record still owns the buffer.
    r.io.requests.push_back(run_request(2, 0, 1, false));
    drive(&mut r, &mut plant, 10);
    assert!(r.io.episodes.is_empty());
    assert_eq!(r.io.requests.len(), 1, "the request waits");
    assert_eq!(r.exec.counters().requests_accepted, 1);
    assert_eq!(r.exec.mode(), ControllerMode::Hold);
    // Buffers come back: the record goes, unchanged, then the request runs.
    drive(&mut r, &mut plant, 30);
    assert_eq!(r.link_errors.mailbox_full, 30);
    assert_eq!(
        r.link_errors.last,
        Some(IoError::MailboxFull(Topic::Episode))
    );
    let rec = &r.io.episodes[0];
    assert_eq!((rec.episode_id, rec.steps), (id, steps));
    assert_eq!((rec.request_id, rec.end), (1, EpisodeEnd::Complete as u32));
    assert_eq!(r.exec.counters().requests_accepted, 2);
    for _ in 0..1000 {
        if r.io.episodes.len() == 2 {
            break;
        }
        drive(&mut r, &mut plant, 1);
    }
    let rec = &r.io.episodes[1];
    assert_eq!((rec.episode_id, rec.request_id), (id + 1, 2));
    assert_eq!(rec.end, EpisodeEnd::Complete as u32);
}
