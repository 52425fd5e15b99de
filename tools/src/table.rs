//! A table of the reports (docs/architecture.md §11), rendered as aligned text for the terminal and
//! `report.txt`, and as HTML for `report.html`, from the same cells so that the two never
//! disagree.

/// A titled table: the title heads the first column; every cell is already formatted.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    pub title: String,
    pub columns: Vec<String>,
    pub rows: Vec<Vec<String>>,
    /// A line under the table (what a reader must know to read it).
    pub note: Option<String>,
}

impl Table {
    pub fn new(title: impl Into<String>, columns: &[&str]) -> Self {
        Self { title: title.into(), columns: columns.iter().map(|c| c.to_string()).collect(), rows: Vec::new(), note: None }
    }

    pub fn row(&mut self, cells: Vec<String>) {
        self.rows.push(cells);
    }

    /// Title and column names on the first line, rows indented by two spaces, columns at least
    /// two spaces apart (so that a row splits back into its cells at runs of two spaces).
    pub fn to_text(&self) -> String {
        let count = self.columns.len() + 1;
        let mut widths = vec![0usize; count];
        let width = |s: &str| s.chars().count();
        let first = self.rows.iter().filter_map(|r| r.first()).map(|c| width(c) + 2).max().unwrap_or(0).max(2);
        // A title much wider than the row names goes on a line of its own.
        let title_apart = width(&self.title) > first + 8;
        widths[0] = if title_apart { first } else { width(&self.title) };
        for (i, c) in self.columns.iter().enumerate() {
            widths[i + 1] = width(c);
        }
        for row in &self.rows {
            for (i, cell) in row.iter().enumerate().take(count) {
                let w = width(cell) + if i == 0 { 2 } else { 0 };
                widths[i] = widths[i].max(w);
            }
        }
        let pad = |s: &str, w: usize, left: bool| {
            let fill = " ".repeat(w.saturating_sub(width(s)));
            if left {
                format!("{s}{fill}")
            } else {
                format!("{fill}{s}")
            }
        };
        let mut out = if title_apart { format!("{}\n{}", self.title, " ".repeat(widths[0])) } else { pad(&self.title, widths[0], true) };
        for (i, c) in self.columns.iter().enumerate() {
            out += "  ";
            out += &pad(c, widths[i + 1], false);
        }
        out = out.trim_end().to_string() + "\n";
        for row in &self.rows {
            let mut line = String::from("  ");
            for (i, cell) in row.iter().enumerate().take(count) {
                if i == 0 {
                    line += &pad(cell, widths[0] - 2, true);
                } else {
                    line += "  ";
                    line += &pad(cell, widths[i], false);
                }
            }
            out += line.trim_end();
            out += "\n";
        }
        if let Some(note) = &self.note {
            out += &format!("  ({note})\n");
        }
        out
    }

    /// The table as HTML: the title as its caption only (the first column's head stays empty,
    /// so that the title is not read twice), every cell escaped.
    pub fn to_html(&self) -> maud::Markup {
        maud::html! {
            div.table {
                table {
                    caption { (self.title) }
                    thead { tr { th {} @for c in &self.columns { th { (c) } } } }
                    tbody {
                        @for row in &self.rows {
                            tr {
                                @for (i, cell) in row.iter().enumerate() {
                                    @if i == 0 { th { (cell) } } @else { td { (cell) } }
                                }
                            }
                        }
                    }
                }
                @if let Some(note) = &self.note { p.note { (note) } }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_rows_split_back_into_their_cells() {
        let mut table = Table::new("deadline ledger (µs)", &["count", "p50"]);
        table.row(vec!["end_to_end".into(), "3000".into(), "25.1".into()]);
        table.row(vec!["a longer name here".into(), "1".into(), "—".into()]);
        let text = table.to_text();
        let rows: Vec<Vec<&str>> =
            text.lines().skip(1).map(|l| l.trim().split("  ").map(str::trim).filter(|c| !c.is_empty()).collect()).collect();
        assert_eq!(rows[0], ["end_to_end", "3000", "25.1"]);
        assert_eq!(rows[1], ["a longer name here", "1", "—"]);
        assert!(table.to_html().into_string().contains("<td>25.1</td>"));
    }
}
