//! The annotation session without HTTP or a browser: clicks in, log and label files out, refusals, resume.

use std::io::Write as _;

use less_annotate::session::ClickRequest;
use less_annotate::{AnnotateError, Part, Session};
use less_core::annotate;
use less_core::campaign::{self, subsequence_seed};
use less_core::dataset::clicks::{read_log, LOG_FILE};
use less_core::LabelSpace;

mod common;
use common::{dataset, session, words};

const KITTI: LabelSpace = LabelSpace::SemanticKitti;

/// (scan, point within it) of fused point `p`.
fn at(part: &Part, p: usize) -> (usize, u32) {
    let k = part.cloud.scan_offsets.iter().rposition(|&o| o <= p).unwrap();
    (part.cloud.scan_ids[k], (p - part.cloud.scan_offsets[k]) as u32)
}

fn request(part: &Part, p: usize, class: u8) -> ClickRequest {
    let (scan, point) = at(part, p);
    ClickRequest { scan, point, class }
}

#[test]
fn clicks_are_synced_derived_into_label_files_undone_and_resumed() {
    let (_d, ds) = dataset();
    let labels = tempfile::tempdir().unwrap();
    let out = labels.path().join("LABELS");
    let mut s = Session::open(session(&ds, &out, 0)).unwrap();
    assert_eq!(s.parts, vec![0..3, 3..6]);
    let scans = s.scans_of(0).unwrap();
    let part = Part::prepare(&s.seq, s.space, &s.campaign, 0, scans).unwrap();
    // A non-ground component of a few hundred points and two of its points.
    let comp = &part.components;
    let c = (comp.n_ground()..comp.len()).find(|&c| comp.sizes[c] >= 20).expect("an object component") as u32;
    let members: Vec<usize> = (0..part.cloud.len()).filter(|&i| comp.id[i] == c).collect();
    let (a, b) = (members[0], members[members.len() - 1]);
    let car = KITTI.class_id("car").unwrap();
    let pole = KITTI.class_id("pole").unwrap();
    let r1 = s.click(&part, &request(&part, a, car)).unwrap();
    assert_eq!(r1.component, Some(c));
    let log = out.join(LOG_FILE);
    assert_eq!(read_log(&log).unwrap().0, vec![r1.clone()], "the click is in the log when click() returns");

    // One class clicked: the component propagates it, weak labels allow it, the clicked point is sparse.
    let base = out.join("sequences").join("00");
    let names: Vec<String> = part.cloud.scan_ids.iter().map(|&i| s.seq.scan_name(i)).collect();
    let check = |expect_prop: Option<u8>, expect_mask: u32, sparse: &[(usize, u8)]| {
        for (k, name) in names.iter().enumerate() {
            let prop = words(&base.join("labels").join(format!("{name}.label")));
            let weak = words(&base.join("weak").join(format!("{name}.weak")));
            let sp = words(&base.join("sparse").join(format!("{name}.label")));
            let range = part.cloud.scan_slice(k);
            assert_eq!(prop.len(), range.len());
            for (q, i) in range.enumerate() {
                let inside = comp.id[i] == c;
                let want = if inside { expect_prop.map_or(0, |k| KITTI.learning_map_inv(k) as u32) } else { 0 };
                assert_eq!(prop[q], want, "propagated, scan {name} point {q}");
                assert_eq!(weak[q], if inside { expect_mask } else { 0 }, "weak, scan {name} point {q}");
                let want_sparse =
                    sparse.iter().find(|&&(p, _)| p == i).map_or(0, |&(_, k)| KITTI.learning_map_inv(k) as u32);
                assert_eq!(sp[q], want_sparse, "sparse, scan {name} point {q}");
            }
        }
    };
    check(Some(car), 1 << car, &[(a, car)]);
    assert_ne!(KITTI.learning_map_inv(car), 0);

    // A second class in the same component: weak labels allow both, nothing propagates.
    s.click(&part, &request(&part, b, pole)).unwrap();
    check(None, (1 << car) | (1 << pole), &[(a, car), (b, pole)]);
    assert_eq!(s.shown(&part).unwrap().len(), 2);

    // Undo takes back the last click only.
    let u = s.undo(&part).unwrap().unwrap();
    assert!(u.undo && u.class == pole && (u.scan, u.point) == at(&part, b));
    check(Some(car), 1 << car, &[(a, car)]);
    assert_eq!(s.summary()[0].clicks, 1);
    let spent = s.time_ms();
    drop(s);

    // A restart resumes the log: the same effective clicks, the time going on from where it was.
    let s = Session::open(session(&ds, &out, 0)).unwrap();
    assert!(s.warning.is_none());
    assert_eq!(s.records().len(), 3);
    assert_eq!(s.summary()[0].clicks, 1);
    assert_eq!(s.resume_at(), 0);
    assert!(s.time_ms() >= u.time_ms && u.time_ms <= spent);
    drop(s);

    // A kill in the middle of a write leaves a torn last line: dropped with a warning, the rest kept.
    std::fs::OpenOptions::new().append(true).open(&log).unwrap().write_all(br#"{"sequence":"00","subsequ"#).unwrap();
    let s = Session::open(session(&ds, &out, 0)).unwrap();
    let w = s.warning.clone().expect("a warning for the torn line");
    assert!(w.contains("line 4") && w.contains(LOG_FILE), "{w}");
    assert_eq!(s.records().len(), 3);
}

#[test]
fn bad_clicks_are_refused_with_nothing_written() {
    let (_d, ds) = dataset();
    let labels = tempfile::tempdir().unwrap();
    let out = labels.path().to_path_buf();
    let mut s = Session::open(session(&ds, &out, 0)).unwrap();
    let part = Part::prepare(&s.seq, s.space, &s.campaign, 0, s.scans_of(0).unwrap()).unwrap();
    let other = Part::prepare(&s.seq, s.space, &s.campaign, 1, s.scans_of(1).unwrap()).unwrap();
    let n0 = part.cloud.scan_slice(0).len() as u32;
    let bad = [
        (ClickRequest { scan: 0, point: 0, class: 0 }, "class 0 is not a class"),
        (ClickRequest { scan: 0, point: 0, class: 20 }, "class 20 is not a class"),
        (ClickRequest { scan: 0, point: n0, class: 1 }, "past the end of scan 0"),
        // A point of the other sub-sequence (its fused point 10 is in scan 3, of scans 3..6), sent to this one.
        (request(&other, 10, 1), "scan 3 is not in this sub-sequence"),
    ];
    for (req, says) in bad {
        match s.click(&part, &req) {
            Err(AnnotateError::Refused(m)) => assert!(m.contains(says), "{m}"),
            other => panic!("{req:?}: expected a refusal, got {other:?}"),
        }
    }
    assert_eq!(std::fs::metadata(out.join(LOG_FILE)).unwrap().len(), 0, "nothing in the log");
    assert!(!out.join("sequences").exists(), "no label files");
    assert!(s.undo(&part).unwrap().is_none(), "nothing to undo");
    assert!(s.scans_of(2).is_err());
}

#[test]
fn one_session_per_labels_folder_and_one_set_of_components() {
    let (_d, ds) = dataset();
    let labels = tempfile::tempdir().unwrap();
    let out = labels.path().to_path_buf();
    let s = Session::open(session(&ds, &out, 0)).unwrap();
    match Session::open(session(&ds, &out, 0)) {
        Err(AnnotateError::Locked { path }) => assert_eq!(path, out),
        other => panic!("a second session: {:?}", other.err()),
    }
    drop(s);
    // Clicks made on the components of campaign seed 0 must not be mixed with those of seed 1.
    let e = Session::open(session(&ds, &out, 1)).err().expect("other components refused").to_string();
    assert!(e.contains("campaign.json") && e.contains("campaign seed 0, not 1"), "{e}");
    // An unknown sequence names the ones there are.
    let mut cfg = session(&ds, &out, 0);
    cfg.sequence = "42".into();
    let e = Session::open(cfg).err().unwrap().to_string();
    assert!(e.contains("42") && e.contains("00"), "{e}");
}

#[test]
fn a_second_server_on_the_same_port_is_refused_before_writing() {
    let (_d, ds) = dataset();
    let labels = tempfile::tempdir().unwrap();
    let first = less_annotate::bind(less_annotate::Options {
        session: session(&ds, &labels.path().join("a"), 0),
        host: [127, 0, 0, 1].into(),
        port: 0,
    })
    .unwrap();
    let out = labels.path().join("b");
    let e = less_annotate::bind(less_annotate::Options {
        session: session(&ds, &out, 0),
        host: [127, 0, 0, 1].into(),
        port: first.addr.port(),
    })
    .err()
    .unwrap();
    assert!(matches!(e, AnnotateError::Bind { .. }), "{e}");
    assert!(e.to_string().contains(&first.addr.to_string()) && e.to_string().contains("--port"), "{e}");
    assert!(!out.exists(), "the second server wrote nothing");
    assert!(first.token.is_none() && first.url.ends_with('/'), "loopback needs no token: {}", first.url);
}

/// One HTTP/1.1 GET over a plain socket: the status code and the body.
fn get(addr: std::net::SocketAddr, path: &str, header: Option<(&str, &str)>) -> (u16, String) {
    use std::io::Read as _;
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    let extra = header.map(|(k, v)| format!("{k}: {v}\r\n")).unwrap_or_default();
    write!(s, "GET {path} HTTP/1.1\r\nHost: {addr}\r\n{extra}Connection: close\r\n\r\n").unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let code = text.split(' ').nth(1).unwrap().parse().unwrap();
    (code, text.split("\r\n\r\n").nth(1).unwrap_or_default().to_string())
}

#[test]
fn beyond_loopback_every_request_needs_the_token() {
    let (_d, ds) = dataset();
    let labels = tempfile::tempdir().unwrap();
    let server = less_annotate::bind(less_annotate::Options {
        session: session(&ds, labels.path(), 0),
        host: [0, 0, 0, 0].into(),
        port: 0,
    })
    .unwrap();
    let token = server.token.clone().expect("a token beyond loopback");
    assert_eq!(token.len(), 32);
    assert!(server.url.ends_with(&format!("?token={token}")), "{}", server.url);
    let addr = std::net::SocketAddr::from(([127, 0, 0, 1], server.addr.port()));
    let running = server.spawn();
    for path in ["/", "/app.js", "/api/session", "/api/sub/0/points"] {
        assert_eq!(get(addr, path, None).0, 401, "{path} without the token");
        assert_eq!(get(addr, path, Some(("x-less-token", "0123"))).0, 401, "{path} with a wrong token");
    }
    let (code, body) = get(addr, "/api/session", Some(("x-less-token", &token)));
    assert_eq!(code, 200, "{body}");
    assert!(body.contains("\"sequence\":\"00\"") && body.contains("\"car\""), "{body}");
    let (code, page) = get(addr, &format!("/?token={token}"), None);
    assert_eq!(code, 200);
    assert!(page.contains(&format!("app.js?token={token}")), "the page asks for its script with the token");
    running.stop().unwrap();
}

/// The tool, fed the simulated annotator's choices click by click, writes a log from which the campaign
/// derives exactly the simulated campaign's labels; and the label files the tool wrote are those labels.
#[test]
fn the_simulated_annotators_clicks_through_the_tool_give_the_simulated_campaigns_labels() {
    let (_d, ds) = dataset();
    let labels = tempfile::tempdir().unwrap();
    let out = labels.path().to_path_buf();
    let mut s = Session::open(session(&ds, &out, 3)).unwrap();
    let cfg = s.campaign.clone();
    for j in 0..s.parts.len() {
        let part = Part::prepare(&s.seq, s.space, &cfg, j, s.scans_of(j).unwrap()).unwrap();
        let truth = part.cloud.labels.clone().unwrap();
        let key = subsequence_seed(cfg.seed, "00", j);
        let clicks = annotate::label_components(&truth, &part.components.id, part.components.len(), 19, &cfg.rule, key);
        assert!(!clicks.is_empty());
        for (&p, &k) in clicks.point.iter().zip(&clicks.class) {
            s.click(&part, &request(&part, p as usize, k)).unwrap();
        }
    }
    let seq = s.seq.clone();
    let records = s.records().to_vec();
    drop(s);
    let pb = indicatif::ProgressBar::hidden();
    let mut simulated = Vec::new();
    campaign::run_less::<less_core::dataset::DatasetError>(&seq, KITTI, &cfg, &pb, |a| {
        simulated.push(less_core::labels::derive(
            &a.cloud,
            a.components.as_ref().map(|c| (&c.id[..], c.len())),
            &a.clicks,
        ));
        Ok(())
    })
    .unwrap();
    let mut human = Vec::new();
    campaign::run_human::<less_core::dataset::DatasetError>(
        &seq,
        KITTI,
        &cfg,
        &records,
        &out.join(LOG_FILE),
        &pb,
        |a| {
            human.push(less_core::labels::derive(
                &a.cloud,
                a.components.as_ref().map(|c| (&c.id[..], c.len())),
                &a.clicks,
            ));
            Ok(())
        },
    )
    .unwrap();
    assert_eq!(human, simulated);
    let base = out.join("sequences").join("00");
    let mut propagated = 0;
    for t in simulated.iter().flatten() {
        let name = seq.scan_name(t.scan);
        let prop: Vec<u32> = t.propagated.iter().map(|&k| KITTI.learning_map_inv(k) as u32).collect();
        assert_eq!(words(&base.join("labels").join(format!("{name}.label"))), prop, "propagated of scan {name}");
        assert_eq!(words(&base.join("weak").join(format!("{name}.weak"))), t.weak, "weak of scan {name}");
        propagated += t.propagated.iter().filter(|&&k| k != 0).count();
    }
    assert!(propagated > 1000, "the comparison covers real propagation ({propagated} points)");
}
