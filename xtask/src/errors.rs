//! `cargo xtask errors`: where a finished run's errors go, class by class, from the confusion matrix its
//! scoring stored (`confusion.json`), optionally against a second run scored on the same validation scans.
//! It reads no data and runs no model, so it answers "where does this row lose to that one" in an instant.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use less_core::eval::Confusion;
use less_core::LabelSpace;

/// A run folder's stored confusion and the settings that say which scans it counts.
struct Scored {
    dir: PathBuf,
    confusion: Confusion,
    /// The dataset's identity and `eval_every`, as its `config.json` records them.
    scans: (Option<serde_json::Value>, Option<serde_json::Value>),
}

fn read(dir: &Path) -> Result<Scored> {
    let cpath = dir.join("confusion.json");
    if !cpath.is_file() {
        bail!("{}: no such file; is {} the folder of a finished training run?", cpath.display(), dir.display());
    }
    let text = std::fs::read_to_string(&cpath).with_context(|| format!("reading {}", cpath.display()))?;
    let confusion: Confusion =
        serde_json::from_str(&text).with_context(|| format!("{}: not a confusion matrix", cpath.display()))?;
    if confusion.n < 2 || confusion.counts.len() != confusion.n * confusion.n {
        bail!(
            "{}: {} counts for n = {}, expected n x n with n at least 2",
            cpath.display(),
            confusion.counts.len(),
            confusion.n
        );
    }
    let kpath = dir.join("config.json");
    let text = std::fs::read_to_string(&kpath).with_context(|| format!("reading {}", kpath.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", kpath.display()))?;
    let scans = (v.pointer("/config/identity").cloned(), v.pointer("/config/eval_every").cloned());
    Ok(Scored { dir: dir.to_path_buf(), confusion, scans })
}

fn thousands(n: u64) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (i, ch) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(ch);
    }
    out
}

/// Prints, for every class, its IoU and the `top` other classes its false positives come from and its
/// false negatives go to; with `against`, the second run's figures beside each, the classes ordered by how
/// much the first run loses, and the other classes by how much the two runs differ on them.
pub fn run(dir: &Path, against: Option<&Path>, top: usize) -> Result<()> {
    let a = read(dir)?;
    let b = against.map(read).transpose()?;
    if let Some(b) = &b {
        if a.confusion.n != b.confusion.n {
            bail!(
                "{} has {} classes and {} has {}: the runs are of different label spaces",
                a.dir.display(),
                a.confusion.n - 1,
                b.dir.display(),
                b.confusion.n - 1
            );
        }
        if a.scans != b.scans {
            bail!(
                "{} and {} were scored on different validation scans (dataset identity and eval_every {:?} against {:?}); their confusions do not compare",
                a.dir.display(),
                b.dir.display(),
                a.scans,
                b.scans
            );
        }
    }
    let n = a.confusion.n;
    let Some(space) = LabelSpace::with_classes(n - 1) else {
        bail!(
            "{}: {} classes match no label space (SemanticKITTI has 19, nuScenes 16)",
            a.dir.join("confusion.json").display(),
            n - 1
        );
    };
    let name = |c: usize| space.class_name(c as u8);
    // Written, not printed: a closed pipe (`| head`) ends the command with an error instead of a panic.
    let mut out = std::io::stdout().lock();
    let (sa, sb) = (a.confusion.scores(), b.as_ref().map(|b| b.confusion.scores()));
    let mut classes: Vec<usize> = (1..n).collect();
    if let Some(sb) = &sb {
        classes.sort_by(|&x, &y| (sa.iou[x] - sb.iou[x]).total_cmp(&(sa.iou[y] - sb.iou[y])).then(x.cmp(&y)));
    }
    match &b {
        Some(b) => writeln!(
            out,
            "errors of {} (A) against {} (B), per class from the confusion of their scored validation scans; classes by A's IoU minus B's, lowest first; each count A / B",
            a.dir.display(),
            b.dir.display()
        ),
        None => writeln!(out, "errors of {}, per class from the confusion of its scored validation scans", a.dir.display()),
    }?;
    writeln!(
        out,
        "mIoU {:.1}{}",
        100.0 * sa.miou,
        sb.as_ref().map_or(String::new(), |sb| format!(
            " / {:.1} ({:+.1})",
            100.0 * sb.miou,
            100.0 * (sa.miou - sb.miou)
        ))
    )?;
    // One side of a class's errors: the `top` other classes, with B's count for the same class beside A's.
    let side = |ea: &[(usize, u64)], eb: Option<&[(usize, u64)]>| -> String {
        let count = |e: &[(usize, u64)], c: usize| e.iter().find(|x| x.0 == c).map_or(0, |x| x.1);
        let mut others: Vec<usize> = ea.iter().map(|x| x.0).collect();
        if let Some(eb) = eb {
            others.extend(eb.iter().map(|x| x.0).filter(|c| !ea.iter().any(|x| x.0 == *c)));
            // By how much the runs differ on each, then by A's count, then class order.
            others.sort_by_key(|&c| {
                (std::cmp::Reverse(count(ea, c).abs_diff(count(eb, c))), std::cmp::Reverse(count(ea, c)), c)
            });
        }
        let total_a: u64 = ea.iter().map(|x| x.1).sum();
        let head = match eb {
            Some(eb) => format!("{} / {}", thousands(total_a), thousands(eb.iter().map(|x| x.1).sum())),
            None => thousands(total_a),
        };
        let items: Vec<String> = others
            .iter()
            .take(top)
            .map(|&c| match eb {
                Some(eb) => format!("{} {} / {}", name(c), thousands(count(ea, c)), thousands(count(eb, c))),
                None => format!("{} {}", name(c), thousands(count(ea, c))),
            })
            .collect();
        if items.is_empty() {
            head
        } else {
            format!("{head}: {}", items.join(", "))
        }
    };
    for c in classes {
        let ea = a.confusion.errors(c);
        let eb = b.as_ref().map(|b| b.confusion.errors(c));
        match &sb {
            Some(sb) => writeln!(
                out,
                "{}: IoU {:.1} / {:.1} ({:+.1}), {} points",
                name(c),
                100.0 * sa.iou[c],
                100.0 * sb.iou[c],
                100.0 * (sa.iou[c] - sb.iou[c]),
                thousands(sa.support[c])
            ),
            None => writeln!(out, "{}: IoU {:.1}, {} points", name(c), 100.0 * sa.iou[c], thousands(sa.support[c])),
        }?;
        writeln!(
            out,
            "  predicted on other classes' points: {}",
            side(&ea.false_positives, eb.as_ref().map(|e| &e.false_positives[..]))
        )?;
        writeln!(
            out,
            "  its points predicted as: {}",
            side(&ea.false_negatives, eb.as_ref().map(|e| &e.false_negatives[..]))
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::thousands;

    #[test]
    fn thousands_are_grouped_by_three() {
        assert_eq!(thousands(0), "0");
        assert_eq!(thousands(999), "999");
        assert_eq!(thousands(1000), "1,000");
        assert_eq!(thousands(257487), "257,487");
        assert_eq!(thousands(1234567), "1,234,567");
    }
}
