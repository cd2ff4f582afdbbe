"""From results and run folders to the figures, tables, checks and report.html."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rich.console import Console

from adamap import config as configs
from adamap.evaluation import benches, figures, metrics as m, paper, tables
from adamap.evaluation.checks import as_dicts, checks
from adamap.evaluation.plan import Plan
from adamap.evaluation.presets import ABLATIONS, Preset, Scenario
from adamap.evaluation.report import Section, write_report


def _base_runs(plan: Plan, runs) -> dict[str, m.RunData]:
    return {p.system: runs.data(p) for p in plan.base if runs.data(p) is not None}


def overall_sections(results: dict, base_runs: dict[str, m.RunData], *, scenario: Scenario, out_dir: Path) -> list[Section]:
    systems = results["systems"]
    where = f"{scenario.cavs} CAVs, {scenario.frames} frames, {scenario.bandwidth_hz / 1e3:g} kHz, H = {scenario.budget_ms:g} ms"
    lat = figures.latency_cdf({n: m.latencies_ms(r) for n, r in base_runs.items()}, budget_ms=scenario.budget_ms,
                              paper_note=f"paper (150 CAVs, 200 kHz): AdaMap mean {paper.OVERALL['adamap_latency_ms_mean']:g} ms, "
                                         f"{100 * paper.OVERALL['adamap_within_100ms']:.1f} % ≤ 100 ms;\nVIPS "
                                         "{:g} ± {:g} s, Where2comm {:g} ± {:g} s".format(*paper.OVERALL["vips_latency_s"],
                                                                                        *paper.OVERALL["where2comm_latency_s"]),
                              path=out_dir / "latency_cdf.png")
    loss = figures.loss_cdf({n: m.losses_m(r) for n, r in base_runs.items()},
                            paper_note=f"paper: AdaMap loss mean {paper.OVERALL['adamap_loss_mean']}, p95 "
                                       f"{paper.OVERALL['adamap_loss_p95']} (no unit given; ours: CD-L1 in metres)",
                            path=out_dir / "loss_cdf.png")
    sections = [Section(title=f"Overall performance ({where})",
                        text="Latency CDF of every CAV-frame (a lost report never arrives and stays above every "
                             "latency); loss CDF of the per-CAV-frame mean reconstruction CD. Systems that send points "
                             "with lossless zstd have CD 0 by construction.",
                        figures=[lat.name, loss.name], tables=[("systems at the base point", tables.systems_table(systems))])]
    if "adamap" in base_runs:
        run = base_runs["adamap"]
        sel = figures.selection_over_frames(m.selected_share_per_frame(run), paper_share=paper.SELECTION["selected_share"],
                                            path=out_dir / "selection_over_frames.png")
        rf = figures.rf_over_frames(m.rf_counts_per_frame(run),
                                    paper_note=f"paper: RF 32 {100 * paper.SELECTION['rf32_share']:.1f} %, "
                                               f"RF 64 {100 * paper.SELECTION['rf64_share']:.2f} % of AdaMap's latents",
                                    path=out_dir / "rf_over_frames.png")
        sections.append(Section(title="AdaMap's selection and RFs over the frames", figures=[sel.name, rf.name]))
    if base_runs:
        size = figures.transmission_over_frames({n: m.bytes_per_frame(r) for n, r in base_runs.items()},
                                                paper_note=_transmission_note(), path=out_dir / "transmission_over_frames.png")
        sections.append(Section(title="Transmission size per frame", text="Total bytes on the uplink of all CAVs per frame, "
                                "counted from the encoded reports (every byte the radio carries: header, boxes, latents, "
                                "points). " + _reuse_note(), figures=[size.name]))
    return sections


def _transmission_note() -> str:
    t = paper.TRANSMISSION
    return (f"paper: AdaMap -{100 * t['adamap_reduction_vs_vips']:.1f} % vs VIPS, -{100 * t['adamap_reduction_vs_where2comm']:.2f} %"
            f" vs Where2comm;\nReuse -{100 * t['reuse_reduction_vs_adamap']:.1f} % vs AdaMap")


def _reuse_note() -> str:
    """What the paper's own reductions imply for AdaMap-Reuse against AdaMap (they disagree)."""
    t = paper.TRANSMISSION
    implied = (1 - t["reuse_reduction_vs_vips"]) / (1 - t["adamap_reduction_vs_vips"])
    return (f"The paper's Reuse figures disagree with each other: -{100 * t['reuse_reduction_vs_vips']:.1f} % vs VIPS and "
            f"AdaMap's -{100 * t['adamap_reduction_vs_vips']:.1f} % vs VIPS make Reuse {100 * implied:.0f} % of AdaMap "
            f"(-{100 * (1 - implied):.1f} %), not the -{100 * t['reuse_reduction_vs_adamap']:.1f} % it states.")


def _distance_section(rows: list[dict], *, out_dir: Path, h: float, name: str, xlabel: str, title: str, table: str,
                      text: str) -> Section:
    """Mean loss and p99 latency against a distance (`loss_vs_{name}.png`, `latency_vs_{name}.png`) with its table."""
    xs, loss = _series(rows, _cd)
    _, lat = _series(rows, _p99)
    f1 = figures.sweep_lines(xs, loss, xlabel=xlabel, ylabel="mean reconstruction CD-L1 (m)", path=out_dir / f"loss_vs_{name}.png",
                             paper_note="paper: AdaMap keeps the latency and pays in loss as the BS moves away")
    f2 = figures.sweep_lines(xs, lat, xlabel=xlabel, ylabel="p99 end-to-end latency (ms)", log_y=True, budget_ms=h,
                             path=out_dir / f"latency_vs_{name}.png")
    return Section(title=title, text=text, figures=[f1.name, f2.name], tables=[(table, tables.sweep_table(rows, x_label="distance m"))])


def _series(sweep: list[dict], key) -> tuple[list, dict[str, list]]:
    xs = [row["x"] for row in sweep]
    names = sorted({n for row in sweep for n in row["systems"]})
    return xs, {n: [key(row["systems"][n]) if n in row["systems"] else None for row in sweep] for n in names}


def _mean(metrics: dict):
    return (metrics["latency_ms"] or {}).get("mean")


def _p99(metrics: dict):
    return (metrics["latency_ms"] or {}).get("p99")


def _cd(metrics: dict):
    return metrics["loss"]["cd_m_mean"]


def sweep_sections(results: dict, *, scenario: Scenario, out_dir: Path) -> list[Section]:
    sweeps, sections, h = results["sweeps"], [], scenario.budget_ms
    cavs = sweeps.get("cavs", [])
    if cavs:
        xs, loss = _series(cavs, _cd)
        _, lat = _series(cavs, _mean)
        f1 = figures.sweep_lines(xs, loss, xlabel="CAVs", ylabel="mean reconstruction CD-L1 (m)", path=out_dir / "loss_vs_cavs.png",
                                 paper_note=f"paper: AdaMap's loss at 50 CAVs {100 * paper.SCALABILITY['loss_reduction_50_vs_150']:.1f} % below 150")
        f2 = figures.sweep_lines(xs, lat, xlabel="CAVs", ylabel="mean end-to-end latency (ms)", log_y=True, budget_ms=h,
                                 path=out_dir / "latency_vs_cavs.png",
                                 paper_note=f"paper: AdaMap {paper.SCALABILITY['adamap_50_cavs_latency_ms_mean']} ms at 50 CAVs")
        sections.append(Section(title="Scalability: number of CAVs", figures=[f1.name, f2.name],
                                tables=[("CAV sweep", tables.sweep_table(cavs, x_label="CAVs"))]))
    budget = sweeps.get("budget", [])
    if budget:
        points = [(row["x"], _p99(row["systems"]["adamap"]), _cd(row["systems"]["adamap"]))
                  for row in budget if "adamap" in row["systems"]]
        p = paper.PARETO
        f = figures.pareto(points, path=out_dir / "pareto.png",
                           paper_note=f"paper: lowest p99 {p['lowest_p99_ms']} ms at loss {p['loss_at_lowest_p99']};\n"
                                      f"lowest loss {p['lowest_loss']} at p99 {p['p99_ms_at_lowest_loss']:g} ms")
        sections.append(Section(title="Pareto boundary (varying H)", figures=[f.name],
                                tables=[("H sweep", tables.sweep_table(budget, x_label="H ms"))]))
    bandwidth = sweeps.get("bandwidth", [])
    if bandwidth:
        xs, lat = _series(bandwidth, _mean)
        b = paper.BANDWIDTH
        f1 = figures.sweep_lines(xs, lat, xlabel="bandwidth per CAV (kHz)", ylabel="mean end-to-end latency (ms)", log_y=True,
                                 budget_ms=h, path=out_dir / "latency_vs_bandwidth.png",
                                 paper_note=f"paper at +100 kHz: VIPS -{100 * b['vips_latency_reduction_300khz']:.1f} %, "
                                            f"Where2comm -{100 * b['where2comm_latency_reduction_300khz']:.1f} % latency")
        hists = {f"{row['x']:g} kHz": row["systems"]["adamap"]["rf_histogram"] or {} for row in bandwidth if "adamap" in row["systems"]}
        f2 = figures.rf_bars(hists, xlabel="AdaMap at", path=out_dir / "rf_vs_bandwidth.png",
                             paper_note=f"paper: mean RF {b['adamap_rf_mean_200khz']} at 200 kHz, {b['adamap_rf_mean_300khz']} at 300 kHz")
        sections.append(Section(title="Adaptability: bandwidth", figures=[f1.name, f2.name],
                                tables=[("bandwidth sweep", tables.sweep_table(bandwidth, x_label="kHz"))]))
    binned = sweeps.get("bs_distance", [])
    if binned:
        bins = ", ".join(f"{lo:g}-{hi:g} m" if hi is not None else f"{lo:g} m and more" for lo, hi in (row["bin_m"] for row in binned))
        sections.append(_distance_section(
            binned, out_dir=out_dir, h=h, name="bs_distance", xlabel="vehicle-to-BS distance (m, mean of the bin)",
            title="Adaptability: vehicle-to-BS distance", table="by distance",
            text=f"The base point's CAV-frames binned by their CAV's distance to the base station ({bins}; from the "
                 "source's ground-truth poses); x is the bin's mean distance."))
    distance = [row for row in sweeps.get("distance", []) if row["x"] is not None]
    if distance:
        sections.append(_distance_section(
            distance, out_dir=out_dir, h=h, name="distance", xlabel="mean vehicle-to-BS distance (m)",
            title="Moved base station", table="distance sweep",
            text="The base station is moved by the preset's offsets; x is the mean distance of the CAVs to it over the "
                 "run, from the source's ground-truth poses."))
    seeds = sweeps.get("seed", [])
    if len(seeds) > 1:
        sections.append(Section(title="Robustness: seed",
                                text="The base point with other seeds: another town, other traffic, other channel draws.",
                                tables=[("seed sweep", tables.sweep_table(seeds, x_label="seed"))]))
    return sections


def ablation_section(results: dict, *, scenario: Scenario, out_dir: Path) -> list[Section]:
    found = {n: results["systems"][n] for n in ABLATIONS if n in results["systems"]}
    if not found:
        return []
    f = figures.ablation_bars(found, budget_ms=scenario.budget_ms, path=out_dir / "ablations.png",
                              paper_note=f"paper: No_Represent {paper.ABLATION['no_represent_latency_factor']}x AdaMap's mean latency")
    return [Section(title="Impact of individual components", figures=[f.name],
                    tables=[("ablations", tables.systems_table(found))])]


def data_plane_sections(base_runs: dict[str, m.RunData], *, preset: Preset, base: configs.AdaMapConfig, out_dir: Path,
                        run_benches: bool, console: Console) -> list[Section]:
    sections = []
    if run_benches:
        console.print("localization bench (Table 1) ...")
        loc = benches.cached(out_dir / "benches" / "localization.json",
                             {"cavs": preset.localization_cavs, "frames": preset.localization_frames, "seed": base.town.seed},
                             lambda: benches.localization(base, cavs=preset.localization_cavs, frames=preset.localization_frames))
        modes = {mode: np.asarray(loc[mode]["errors_m"]) for mode in ("hybrid", "detection", "tracking")}
        f = figures.localization_cdf(modes, path=out_dir / "localization_cdf.png",
                                     paper_note=f"paper: hybrid {paper.DATA_PLANE['hybrid_error_m_p95']} m at 95 %")
        sections.append(Section(title="Localization (Table 1)", text=f"{loc['setup']['cavs']} CAVs x {loc['setup']['frames']} "
                                "frames, errors against the ground truth, times in thread CPU on one thread.",
                                figures=[f.name], tables=[("Table 1: localization methods", tables.localization_table(loc))]))
    heldout, recon_figures, note = None, [], ""
    if run_benches:
        heldout, note = _representation_bench(out_dir, preset=preset, console=console)
        if heldout is not None:
            recon_figures = [heldout["figure"]]
    fleet_cds: dict[int, list[float]] = {}
    for run in base_runs.values():
        for rf, values in m.object_cds_by_rf(run).items():
            fleet_cds.setdefault(rf, []).extend(values)
    sections.append(Section(title="Reconstruction (Table 2 and the RF 4 / RF 64 example)",
                            text="Fleet CD: every latent sent at the base point, against the object's own scan points. "
                                 "Held-out: the shipped held-out objects. " + note,
                            figures=recon_figures, tables=[("Table 2: loss per RF", tables.loss_per_rf_table(fleet_cds, heldout))]))
    if "adamap" in base_runs:
        sections.append(Section(title="Computation time of the modules (Table 3)", text="AdaMap at the base point, per CAV-frame.",
                                tables=[("Table 3", tables.module_table(m.module_times_ms(base_runs["adamap"])))]))
    return sections


def _representation_bench(out_dir: Path, *, preset: Preset, console: Console) -> tuple[dict | None, str]:
    console.print("representation bench (Table 2, RF 4 / 64 example) ...")
    figure = out_dir / "reconstruction_rf4_rf64.png"
    cache = out_dir / "benches" / "representation.json"
    if not figure.exists() and cache.exists():
        cache.unlink()
    try:
        return benches.cached(cache, benches.representation_params(with_emd=preset.representation_emd),
                              lambda: benches.representation(figure_path=figure, with_emd=preset.representation_emd)), ""
    except (FileNotFoundError, OSError) as error:
        return None, f"The held-out bench could not run: {error}."


def build_report(results: dict, *, plan: Plan, runs, preset: Preset, scenario: Scenario, base: configs.AdaMapConfig,
                 out_dir: Path, benches: bool, console: Console) -> Path:
    """Draw every figure and table into `out_dir`, add the checks to `results`, write report.html."""
    base_runs = _base_runs(plan, runs)
    found = checks(results["systems"], cavs=scenario.cavs, bandwidth_hz=scenario.bandwidth_hz, sweeps=results["sweeps"],
                   base_seed=scenario.seed)
    results["checks"] = as_dicts(found)
    sections = overall_sections(results, base_runs, scenario=scenario, out_dir=out_dir)
    sections += sweep_sections(results, scenario=scenario, out_dir=out_dir)
    sections += ablation_section(results, scenario=scenario, out_dir=out_dir)
    sections += data_plane_sections(base_runs, preset=preset, base=base, out_dir=out_dir, run_benches=benches, console=console)
    failed = results["meta"]["failed"]
    intro = (f"Preset {preset.name}: {len(results['meta']['computed'])} runs computed, {len(results['meta']['reused'])} "
             f"reused, {len(failed)} failed{': ' + ', '.join(failed) if failed else ''}. Every figure is computed from the "
             "run folders under runs/; the paper's numbers are labelled 'paper'.")
    return write_report(out_dir / "report.html", title="AdaMap evaluation", intro=intro, checks=found, sections=sections)
