"""How much of a fit runs with its learning rate at the floor, and whether those epochs change
the weights that training keeps (the best-validation epoch of each net).

Usage: floor_epochs.py MODEL.json… (model sidecars written by `mbrl train`, `mbrl loop`, …)

Per fit: its epochs, the epoch at which every net of the fit is at `min_lr` (a batched fit can
stop only then), and per net whether its best validation loss was reached after it hit the
floor (then stopping at the floor would have kept other weights). Prints one JSON line per
fit and a summary line.
"""
import json
import sys


def analyse(path):
    sidecar = json.load(open(path))
    min_lr = sidecar["model"]["config"]["min_lr"]
    history = sidecar["training"]["history"]
    epochs = len(history)
    units = len(history[0]["lr"])
    at_floor = [next((r["epoch"] for r in history if r["lr"][u] <= min_lr * (1 + 1e-9)), None)
                for u in range(units)]
    best_epoch = []
    for u in range(units):
        vals = [r["val_loss"][u] for r in history]
        best_epoch.append(min(range(epochs), key=lambda e: (vals[e], e)))
    # The lr of epoch e is the one after its schedule step: training at the floor starts at
    # epoch at_floor + 1.
    all_floor = None if None in at_floor else max(at_floor) + 1
    changed = [u for u in range(units)
               if at_floor[u] is not None and best_epoch[u] > at_floor[u]]
    changed_after_all = [u for u in range(units)
                         if all_floor is not None and best_epoch[u] >= all_floor]
    return {
        "file": path,
        "transitions": sidecar["training"]["train_transitions"] + sidecar["training"]["val_transitions"],
        "epochs": epochs,
        "all_at_floor_from": all_floor,
        "epochs_at_floor_all_nets": 0 if all_floor is None else epochs - all_floor,
        "nets": units,
        "nets_improving_after_own_floor": len(changed),
        "nets_improving_after_all_at_floor": len(changed_after_all),
    }


rows = [analyse(p) for p in sys.argv[1:]]
for r in rows:
    print(json.dumps(r))
saved = sum(r["epochs_at_floor_all_nets"] for r in rows)
total = sum(r["epochs"] for r in rows)
print(json.dumps({
    "fits": len(rows),
    "fits_reaching_floor": sum(r["all_at_floor_from"] is not None for r in rows),
    "epochs_saved_by_stopping_at_floor": saved,
    "epochs_total": total,
    "fits_whose_kept_weights_would_change": sum(r["nets_improving_after_all_at_floor"] > 0 for r in rows),
}))
