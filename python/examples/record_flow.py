"""Recording another sampler's loop as a dice trace (docs/recording.md).

usage: python3 python/examples/record_flow.py [OUT] [--scene FILE] [--index N]
       (OUT defaults to out/flow_trace.json; the window is --index N of the scene, as
       `dice predict --scene FILE --index N` numbers them; dice_torch must be importable:
       docs/pytorch.md, "Install")

Then:  build/app/dice render --trace out/flow_trace.json --layout steps --out out/flow_steps.png
       build/app/dice render --trace out/flow_trace.json --layout panel --out out/flow_panel.png

The sampler is a stand-in (standin_flow.py: a flow-matching loop over 10 Euler steps with a
hand-made velocity field); the lines marked `# record` are all that recording adds: five
statements on six lines, one of them inside the loop.
"""
import argparse
import os

from dice_torch import data
from dice_torch.recorder import TraceRecorder  # record
from standin_flow import StandInFlow  # beside this file (a script's folder is on sys.path)

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.join(HERE, "..", "..")


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", nargs="?", default=os.path.join("out", "flow_trace.json"))
    p.add_argument("--scene", default=os.path.join(ROOT, "assets", "scenes", "pedestrians.json"))
    p.add_argument("--index", type=int, default=40)
    p.add_argument("--samples", type=int, default=40)
    p.add_argument("--steps", type=int, default=10)
    a = p.parse_args()

    # The window: 8 observed steps of one agent, its 12-step future and its neighbours (metres).
    scene = data.read_scene_json(a.scene)
    refs = data.enumerate_windows([scene], 8, 12, require_future=False)
    sample = data.build_sample([scene], refs[a.index], 8, 12)

    # The other group's sampling loop, as it was: noise → samples in 10 Euler steps.
    model = StandInFlow(sample.history, T=12, scale=0.5, seed=a.index)
    rec = TraceRecorder.from_sample(sample, states_frame="agent", states_kind="positions",  # record
                                    scale=model.scale, model_name="stand-in flow")  # record
    x = model.sample_noise(a.samples)
    for i in range(a.steps):
        t = i / a.steps
        v = model.velocity(x, t)
        rec.record_step(t, x, x0=x + (1 - t) * v, label=f"t = {t:.1f}")  # record
        x = x + v / a.steps
    rec.finish(x, scores=model.score(x), options={"k": 6, "omega": 0.5})  # record

    if os.path.dirname(a.out):
        os.makedirs(os.path.dirname(a.out), exist_ok=True)
    rec.write(a.out)  # record
    print(f"wrote {a.out}: {a.samples} samples, {a.steps} steps of {sample.scene_name} agent "
          f"{sample.agent_id} at frame {sample.frame}")


if __name__ == "__main__":
    main()
