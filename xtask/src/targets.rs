//! Every `reproduce` target in one registry: its name, the runner that writes its report, whether `all` runs
//! it, and the experiment files it trains from with how its seeds move them (which also says whether
//! `--seeds` applies). `main` and `learn` look targets up here; nothing else lists them.

use anyhow::Result;

use crate::ctx::Ctx;
use crate::learn::Seeding;
use crate::{clicks, curve, fig2, table1, table2, table4, table5, table6, table7};

/// One reproduce target.
pub struct Target {
    pub name: &'static str,
    /// Writes the target's report into `ctx.out`.
    pub run: fn(&Ctx) -> Result<()>,
    /// Run by `reproduce all`.
    pub in_all: bool,
    /// The experiment files it trains from, `None` for a target that trains nothing.
    pub files: Option<Files>,
}

/// The experiment files a training target reads, and how it moves their rows from one seed to the next.
#[derive(Clone, Copy, Debug)]
pub struct Files {
    /// `experiments` or `ablations`.
    pub folder: &'static str,
    /// File stems in that folder, one per dataset.
    pub stems: &'static [&'static str],
    pub seeding: Seeding,
}

impl Target {
    /// Its seeds come from its experiment file alone (`seeds = N`), so `--seeds` is refused for it.
    pub fn file_seeded(&self) -> bool {
        self.files.is_some_and(|f| f.seeding == Seeding::Training)
    }
}

/// A paper target that trains nothing.
const fn table(name: &'static str, run: fn(&Ctx) -> Result<()>) -> Target {
    Target { name, run, in_all: true, files: None }
}

/// A paper target training from `folder/stem.toml`, each seed drawing its labels anew.
const fn trained(
    name: &'static str,
    run: fn(&Ctx) -> Result<()>,
    folder: &'static str,
    stems: &'static [&'static str],
) -> Target {
    Target { name, run, in_all: true, files: Some(Files { folder, stems, seeding: Seeding::Labels }) }
}

/// The targets in the order `all` runs them. `curve` and `recipe` train 18 and 27 rows for hours on the
/// default profile: they join `all` when their default runs are committed.
pub const TARGETS: &[Target] = &[
    table("table1", table1::run),
    trained("fig2", fig2::run, "experiments", &["fig2"]),
    trained("table2", |c| table2::run(c, "table2"), "experiments", &["table2"]),
    trained("table3", |c| table2::run(c, "table3"), "experiments", &["table3"]),
    trained("table4", table4::run, "ablations", &["table4"]),
    table("table5", table5::table5),
    trained("table6", table6::table6, "experiments", &["table6"]),
    trained("table7", |c| table7::run(c, "table7"), "experiments", &["table7"]),
    trained("tableS1", |c| table2::run(c, "tableS1"), "experiments", &["table3"]),
    table("tableS2", |c| table5::per_class(c, "tableS2")),
    table("tableS3", |c| table5::per_class(c, "tableS3")),
    trained("tableS4", |c| table7::run(c, "tableS4"), "experiments", &["table7"]),
    trained("noise", table6::noise, "experiments", &["noise"]),
    trained("clicks", clicks::run, "experiments", &["clicks"]),
    Target {
        name: "curve",
        run: |c| curve::run(c, &curve::CURVE),
        in_all: false,
        files: Some(Files { folder: "experiments", stems: &["curve", "curve-nuscenes"], seeding: Seeding::Training }),
    },
    Target {
        name: "recipe",
        run: |c| curve::run(c, &curve::RECIPE),
        in_all: false,
        files: Some(Files { folder: "experiments", stems: &["recipe"], seeding: Seeding::Training }),
    },
];

/// The target named `name`.
pub fn find(name: &str) -> Option<&'static Target> {
    TARGETS.iter().find(|t| t.name == name)
}

/// Every target's name, then `all`.
pub fn names() -> String {
    TARGETS.iter().map(|t| t.name).chain(std::iter::once("all")).collect::<Vec<_>>().join(", ")
}
