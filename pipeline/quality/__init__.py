"""Quality without ground truth: per-row signals of a retargeted clip against its source
(signals), verdicts from thresholds kept as data (verdict, data_manifests/quality.toml), scoring
any tool's retargeted BVH files (qa), and the static review page (review_rows, review)."""
