//! The typst `World`: one in-memory main file, fonts from bytes, every other file read from the
//! report folder (and never from outside it).

use std::path::PathBuf;

use typst::diag::{FileError, FileResult};
use typst::foundations::{Bytes, Datetime};
use typst::syntax::{FileId, RootedPath, Source, VirtualPath, VirtualRoot};
use typst::text::{Font, FontBook};
use typst::utils::LazyHash;
use typst::{Library, LibraryExt, World};

/// DejaVu Sans, the font the charts were drawn with (their SVGs ask for "sans-serif", which typst
/// resolves to the document's font). The machines have no system fonts: these are the only ones.
static DEJAVU_SANS: &[u8] = include_bytes!("../../less-report/assets/DejaVuSans.ttf");
/// Its bold face (same release, 2.37, same licence: `assets/DejaVu-LICENSE.txt`), for headings,
/// table headers and verdicts; typst does not embolden a regular face itself.
static DEJAVU_SANS_BOLD: &[u8] = include_bytes!("../assets/DejaVuSans-Bold.ttf");

/// The family name typst knows the embedded font by.
pub(crate) const FONT_FAMILY: &str = "DejaVu Sans";

pub(crate) struct ReportWorld {
    library: LazyHash<Library>,
    book: LazyHash<FontBook>,
    fonts: Vec<Font>,
    main: Source,
    root: PathBuf,
}

impl ReportWorld {
    /// `markup` becomes `/main.typ`; relative paths in it resolve against `root`.
    pub(crate) fn new(root: PathBuf, markup: String) -> Self {
        let fonts: Vec<Font> = [DEJAVU_SANS, DEJAVU_SANS_BOLD]
            .into_iter()
            .flat_map(|data| Font::iter(Bytes::new(data)))
            .collect();
        let book = FontBook::from_fonts(&fonts);
        let main_path = VirtualPath::new("main.typ").expect("a constant, valid virtual path");
        let main_id = RootedPath::new(VirtualRoot::Project, main_path).intern();
        Self {
            library: LazyHash::new(Library::default()),
            book: LazyHash::new(book),
            fonts,
            main: Source::new(main_id, markup),
            root,
        }
    }

    pub(crate) fn main_source(&self) -> &Source {
        &self.main
    }

    fn read(&self, id: FileId) -> FileResult<Vec<u8>> {
        if !matches!(id.root(), VirtualRoot::Project) {
            // No package manager here: the markup never imports packages.
            return Err(FileError::Other(Some(
                "packages are not available when rendering reports".into(),
            )));
        }
        // `realize` refuses paths that would leave the root.
        let path = id.vpath().realize(&self.root).map_err(FileError::Realize)?;
        if path.is_dir() {
            return Err(FileError::IsDirectory);
        }
        std::fs::read(&path).map_err(|e| FileError::from_io(e, &path))
    }
}

impl World for ReportWorld {
    fn library(&self) -> &LazyHash<Library> {
        &self.library
    }

    fn book(&self) -> &LazyHash<FontBook> {
        &self.book
    }

    fn main(&self) -> FileId {
        self.main.id()
    }

    fn source(&self, id: FileId) -> FileResult<Source> {
        if id == self.main.id() {
            return Ok(self.main.clone());
        }
        let bytes = self.read(id)?;
        let text = String::from_utf8(bytes).map_err(|_| FileError::InvalidUtf8)?;
        Ok(Source::new(id, text))
    }

    fn file(&self, id: FileId) -> FileResult<Bytes> {
        if id == self.main.id() {
            return Ok(Bytes::from_string(self.main.text().to_string()));
        }
        self.read(id).map(Bytes::new)
    }

    fn font(&self, index: usize) -> Option<Font> {
        self.fonts.get(index).cloned()
    }

    /// The markup never asks for the date; `None` keeps the output independent of the clock.
    fn today(&self, _offset: Option<typst::foundations::Duration>) -> Option<Datetime> {
        None
    }
}
