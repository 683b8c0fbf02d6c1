# Evaluation of a model on a labelled test set (stages/evaluate.py, EvaluateConfig).
# Risk = squared reconstruction error averaged over channels, resized bilinearly to the label
# resolution; ROC over pixels with vegetation positive, ground negative.
device: cpu             # cpu, cuda, cuda:N, or auto
batch_size: 8           # images per forward pass
smooth_kernel: 0        # smoothing of the error map at model size: 0 = off (as the paper), else odd
smooth: box             # box or gaussian
roc_bins: 8192          # fixed sqrt-spaced bins over raw error in [0, 1] (streaming ROC)
roc_points: 300         # at most this many points in roc.csv
max_fpr: 0.05           # TPR reported at this FPR
label_resize: false     # allow labels of another resolution than their images (same view)
class_map: null         # {ground: [ids], vegetation: [ids], other: [ids], ignore: [ids]}; null: classes.yaml
n_samples: 6            # rows of the sample grid figure
hist_bins: 30           # bins of the per-image mean error histograms
max_images: 0           # evaluate only the first N images (0 = all)
read_threads: 2         # threads decoding images ahead of the model (0 = main thread)
