; Screw disassembly domain of He et al., "Embodied Intelligence in Disassembly: Multimodal
; Perception Cross-validation and Continual Learning in Neuro-Symbolic TAMP", Tables I-III,
; transcribed literally: 7 predicates, 5 primitives, negative preconditions included.
; Which predicates are neural, and which modality computes each, is in disassembly.json.
(define (domain screw-disassembly)
  (:requirements :strips :negative-preconditions)

  (:predicates
    (have_coarse_pose)  ; the robot has obtained the coarse position of the screw
    (pattern)           ; true: the last alignment used vision; false: it used force
    (near_screw)        ; the end-effector is close to the screw
    (above_screw)       ; the end-effector is near the top of the screw
    (disassembled)      ; the screw has been disassembled
    (target_aim)        ; vision: the socket is aligned with the screw, meeting the engagement requirement
    (socketed)          ; force: the socket engages the screw, meeting the disassembly requirement
  )

  (:action Move
    :parameters ()
    :precondition (and (have_coarse_pose) (not (near_screw)))
    :effect (and (near_screw) (above_screw)))

  (:action Mate_vision
    :parameters ()
    :precondition (and (not (pattern)) (near_screw) (not (target_aim)))
    :effect (and (pattern) (above_screw) (target_aim)))

  (:action Mate_force
    :parameters ()
    :precondition (and (pattern) (near_screw) (not (above_screw)) (not (target_aim)))
    :effect (and (not (pattern)) (above_screw) (target_aim)))

  (:action Insert
    :parameters ()
    :precondition (and (target_aim) (above_screw))
    :effect (and (socketed) (not (above_screw))))

  (:action Disassemble
    :parameters ()
    :precondition (and (socketed) (not (disassembled)))
    :effect (disassembled))
)
