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
    /// two spaces apart (so that a row splits back into its cells at runs of two spaces), the
    /// first column to the left and the others to the right; laid out by comfy-table without
    /// borders.
    pub fn to_text(&self) -> String {
        use comfy_table::{CellAlignment, ColumnConstraint, Width};
        let width = |s: &str| s.chars().count();
        let first = self.rows.iter().filter_map(|r| r.first()).map(|c| width(c) + 2).max().unwrap_or(0).max(2);
        // A title much wider than the row names goes on a line of its own.
        let title_apart = width(&self.title) > first + 8;
        let mut table = comfy_table::Table::new();
        table.load_style(comfy_table::presets::NOTHING);
        let head = if title_apart { String::new() } else { self.title.clone() };
        table.set_header(std::iter::once(head).chain(self.columns.iter().cloned()));
        for row in &self.rows {
            table.add_row(row.iter().enumerate().map(|(i, cell)| if i == 0 { format!("  {cell}") } else { cell.clone() }));
        }
        let last = self.columns.len();
        for (i, column) in table.column_iter_mut().enumerate() {
            column.set_padding((0, if i == last { 0 } else { 2 }));
            column.set_cell_alignment(if i == 0 { CellAlignment::Left } else { CellAlignment::Right });
            if i == 0 && title_apart {
                column.set_constraint(ColumnConstraint::LowerBoundary(Width::Fixed(first as u16 + 2)));
            }
        }
        let mut out = if title_apart { format!("{}\n", self.title) } else { String::new() };
        for line in table.lines() {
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
