# The Table I report (stages/report.py, ReportConfig).
decimals: 1             # decimals of percentages in table1.md (AUROC gets 3)
testsets: []            # column order of test sets; empty: sorted ids
figure_dpi: 120         # resolution of reports/figures/roc_<trainset>.png
paper_reference: true   # append the paper's Table I to table1.md for comparison
