"""IOL next-frame keypoint prediction (DESIGN.md pipeline item 2) and its Kalman baseline.

    data       simulated training tracks, tracks from COCO video files
    loss       bivariate Gaussian negative log-likelihood
    train      IOLConfig, train_iol(config, workdir): jitted training with resume
    kalman     the constant-velocity Kalman filter, vmapped over robots and keypoints
    predictor  the interface the tracker uses (init / update / predict / ready / reset), for
               IOL (streaming or windowed) and the Kalman filter; k-step-ahead; weights files
    evaluate   evaluate_iol(gt_video_json): next-frame error per keypoint and speed

The model itself is fishjax.models.iol.  Importing this package imports nothing heavy.
"""
